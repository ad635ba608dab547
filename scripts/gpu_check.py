"""GPU self-check: the rod reference cases on CUDA, and CPU/CUDA parity, as a pass/fail table.

The GPU machine may lack Warp's CPU compiler, so parity is checked against a CPU reference file
made beforehand on any CPU machine:

    python scripts/gpu_check.py --write-cpu-reference parity_cpu.npz          # on a CPU machine
    python scripts/gpu_check.py --device cuda:0 --cpu-reference parity_cpu.npz --json out.json

    python scripts/gpu_check.py --cpu-reference parity_cpu.npz --trajectory parity_cuda.npz --skip-cases
                                                                 # judge a trajectory saved on a device

Parity scenario (`validation/parity.py`): four environments (patients P01/P02, the env's seeded episodes),
100 steps of a fixed, mostly pushing action sequence. Contact-rich rods amplify rounding differences
chaotically (a pushed catheter buckles to one side or the other), so the device's wire tips are
judged against the CPU's own rounding envelope: the reference file holds the CPU run and the same
run with every node moved by `ROUNDING_EPS_MM` (four noise patterns), and per environment the device's distance from the
CPU run, divided by that envelope, must stay within `FIRST_STEP_RATIO` after the first step and
within `MEDIAN_RATIO` in the median over all steps (`validation.parity.envelope_ratios`). The
absolute differences, and a 1e-9 mm CPU sensitivity run, are printed beside them.
"""

import argparse
import io
import json
from pathlib import Path

import numpy as np
import torch

from envs.io_utils import atomic_write_bytes, atomic_write_text
from kernels.rod_solver import SOLVER_PATHS
from validation.parity import (
    FIRST_STEP_RATIO,
    MEDIAN_RATIO,
    ROUNDING_EPS_MM,
    SENSITIVITY_EPS_MM,
    envelope_ratios,
    rounding_runs,
    run_parity,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--write-cpu-reference", type=Path)
    parser.add_argument("--cpu-reference", type=Path)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--skip-cases", action="store_true")
    parser.add_argument("--save-trajectory", type=Path, help="write this device's parity tips/nodes (npz)")
    parser.add_argument("--trajectory", type=Path, help="judge this saved trajectory instead of running one")
    parser.add_argument(
        "--paths",
        default="sequential",
        choices=list(SOLVER_PATHS),
        help="solver paths of the parity run (the CPU reference is always sequential)",
    )
    args = parser.parse_args()

    if args.write_cpu_reference:
        tips, x = run_parity("cpu")
        tips_perturbed, _ = run_parity("cpu", SENSITIVITY_EPS_MM)
        tips_rounding = rounding_runs()
        buf = io.BytesIO()
        np.savez_compressed(buf, tips=tips, x=x, tips_perturbed=tips_perturbed, tips_rounding=tips_rounding)
        atomic_write_bytes(args.write_cpu_reference, buf.getvalue())
        print(f"wrote {args.write_cpu_reference}: tips {tips.shape}, nodes {x.shape}")
        return 0

    from validation.reference_cases import BEAM_CASES, CaseSetup
    from validation.wall_cases import WALL_CASES

    rows = []
    if not args.skip_cases:
        setup = CaseSetup(device=args.device)
        for name, case in {**BEAM_CASES, **WALL_CASES}.items():
            r = case(setup)
            rows.append({"check": name, "error": r.error, "tolerance": r.tolerance, "passed": r.passed})
    if args.cpu_reference:
        ref = np.load(args.cpu_reference)
        if "tips_rounding" not in ref:
            raise SystemExit(
                f"{args.cpu_reference} has no rounding envelope (tips_rounding); write it again with "
                "--write-cpu-reference"
            )
        if args.trajectory:
            saved = np.load(args.trajectory)
            if "tips" not in saved or saved["tips"].shape != ref["tips"].shape:
                raise SystemExit(
                    f"{args.trajectory} holds no parity trajectory of the reference's shape "
                    f"{ref['tips'].shape} (write one with --save-trajectory)"
                )
            tips, x = saved["tips"], saved["x"]
        else:
            tips, x = run_parity(args.device, rod_options=SOLVER_PATHS[args.paths])
        steps = [k for k in (0, 9, 24, 49, 74, 99) if k < len(tips)]
        per_step = np.abs(tips - ref["tips"]).max(axis=(1, 2))  # (steps,) worst env and axis
        envelope = np.abs(ref["tips_rounding"] - ref["tips"][None]).max(axis=(0, 2, 3))
        self_err = np.abs(ref["tips_perturbed"] - ref["tips"]).max(axis=(1, 2))
        for label, err in (
            ("device vs CPU", per_step),
            (f"CPU vs CPU, nodes moved {ROUNDING_EPS_MM:g} mm", envelope),
            (f"CPU vs CPU, nodes moved {SENSITIVITY_EPS_MM:g} mm", self_err),
        ):
            print(
                f"parity: {label}, worst tip difference (mm) per step: " + ", ".join(f"{k}:{err[k]:.2g}" for k in steps)
            )
        if args.save_trajectory:
            buf = io.BytesIO()
            np.savez_compressed(buf, tips=tips, x=x)
            atomic_write_bytes(args.save_trajectory, buf.getvalue())
        first, median = envelope_ratios(tips, ref["tips"], ref["tips_rounding"])
        print(
            "parity: per environment, first-step ratio "
            + " ".join(f"{r:.3g}" for r in first)
            + ", median ratio "
            + " ".join(f"{r:.3g}" for r in median)
        )
        checks = (
            ("parity_first_step_vs_rounding", float(first.max()), FIRST_STEP_RATIO),
            ("parity_median_vs_rounding", float(median.max()), MEDIAN_RATIO),
        )
        for name, err, tol in checks:
            rows.append({"check": name, "error": err, "tolerance": tol, "passed": err <= tol})
    name = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
    print(f"GPU self-check on {name} ({args.device}), parity with solver paths {args.paths!r}")
    print(f"{'check':36s} {'error':>12s} {'tolerance':>10s}  result")
    for r in rows:
        print(f"{r['check']:36s} {r['error']:12.4g} {r['tolerance']:10.3g}  {'PASS' if r['passed'] else 'FAIL'}")
    if args.json:
        atomic_write_text(args.json, json.dumps({"device": name, "paths": args.paths, "rows": rows}, indent=1) + "\n")
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
