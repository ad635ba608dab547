"""How many rod sub-steps an environment step needs: accuracy, robustness and speed per sub-step count.

    python scripts/study_substeps.py --substeps 2 3 5 10 20 40 [--num-envs 16] [--json out.json]
        [--rod stiffness_damping_s=0.2 newton_iterations=2]   # other RodSolverConfig values

The simulator's cost is proportional to `RodSolverConfig.substeps` (default 10 per 1/7.5 s step),
so fewer sub-steps are the largest lever on throughput. Backward Euler is stable at any step, so
the question is fidelity. Three measurements per sub-step count, on the same seeded episodes in
all ten patients:

- one-step error: from the same saved states (each environment a few pushes into its episode),
  one environment step under a fixed action. The wire tip and all nodes are compared with the
  finest count given. One step only, because contact-rich trajectories amplify any difference
  (a 1e-9 mm nudge grows to ~1 mm in five steps; `validation/parity.py`);
- a random-action soak (faults, worst wall penetration, episodes finished);
- the roll of a J-tip in free space whose hub turns 144 deg in six steps
  (`validation.reference_cases.jtip_roll_swing_deg`; a rigid roll gives 144 deg);
- raw simulator env steps/s at that batch size.

Results go to stdout as a table (and JSON); record them in BENCHMARKS.md. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import torch

from envs.config import EnvConfig
from envs.io_utils import atomic_write_text
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv
from kernels.rod_solver import RodSolverConfig
from validation.reference_cases import jtip_roll_swing_deg
from validation.soak import run_soak

PUSH = (1.0, 0.0, 1.0, 0.3)  # catheter and wire forward, the wire turning slowly


ROD_OPTIONS: dict = {}  # --rod KEY=VALUE overrides, applied to every configuration below


def parse_rod_options(items: list[str]) -> dict:
    """KEY=VALUE pairs as RodSolverConfig field values (typed like the defaults); errors name the bad item."""
    defaults = {f.name: f.default for f in dataclasses.fields(RodSolverConfig)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in defaults:
            raise ValueError(f"--rod {item!r}: expected KEY=VALUE with KEY one of {sorted(defaults)}")
        kind = type(defaults[key])
        out[key] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    RodSolverConfig(**out)  # validates the values
    return out


def _config(substeps: int, live: bool = False) -> EnvConfig:
    config = EnvConfig().with_rod(substeps=substeps, **ROD_OPTIONS)
    if live:  # one thread, graphs off: the sub-step count is switched on a live solver
        config = config.with_rod(cpu_threads=1, cpu_graphs=False, cuda_graphs=False)
    return config


def one_step_states(substeps: list[int], num_envs: int, pushes: int, seed: int, device: str) -> dict[int, dict]:
    """Final wire tips and nodes after one step from shared states, per sub-step count."""
    env = ThromboNavEnv(batch_size=[num_envs], device=device, config=_config(10, live=True), seed=seed)
    td = env.reset()
    action = torch.tensor([PUSH] * num_envs, device=env.device)
    for _ in range(pushes):
        td["action"] = action
        td = env.step(td)["next"]
    sim = env.sim
    saved = {name: arr.numpy().copy() for name, arr in sim.state.named().items()}
    a64 = action.to(torch.float64)
    translation = a64[:, [0, 2]] * env.config.translation_limit_mm_s
    rotation = a64[:, [1, 3]] * math.radians(env.config.rotation_limit_deg_s)
    before = sim.wire_tip().cpu().clone()
    out = {}
    for s in substeps:
        for name, arr in sim.state.named().items():
            arr.assign(saved[name])
        sim.solver.config = dataclasses.replace(sim.solver.config, substeps=s)
        sim.step(translation, rotation, env.config.dt)
        tip = sim.wire_tip().cpu().clone()
        out[s] = {"tip": tip, "moved": (tip - before).norm(dim=1), "x": sim.x.cpu().clone(), "fault": sim.fault.cpu()}
    return out


def raw_speed(substeps: int, num_envs: int, steps: int, seed: int, device: str) -> float:
    env = ThromboNavEnv(batch_size=[num_envs], device=device, config=_config(substeps), seed=seed)
    env.reset()
    gen = torch.Generator(device=env.device).manual_seed(seed)

    def step() -> None:
        a = torch.rand(num_envs, ACTION_DIM, generator=gen, device=env.device, dtype=torch.float64) * 2 - 1
        env.sim.step(a[:, [0, 2]] * 40.0, a[:, [1, 3]] * 3.14159, env.config.dt)

    for _ in range(2):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    return num_envs * steps / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--substeps", type=int, nargs="+", default=[2, 3, 5, 10, 20, 40])
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--pushes", type=int, default=6, help="steps into each episode before the compared step")
    parser.add_argument("--soak-steps", type=int, default=100)
    parser.add_argument("--speed-steps", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rod", nargs="*", default=[], help="RodSolverConfig overrides, KEY=VALUE")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    try:
        ROD_OPTIONS.update(parse_rod_options(args.rod))
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    bad = [s for s in args.substeps if s < 1]
    if bad or args.num_envs < 1 or args.pushes < 0 or args.soak_steps < 1 or args.speed_steps < 1:
        parser.error(f"--substeps values (got {bad}) and the counts must be >= 1 (--pushes >= 0)")
    substeps = sorted(set(args.substeps))
    finest = substeps[-1]
    states = one_step_states(substeps, args.num_envs, args.pushes, args.seed, args.device)
    ref = states[finest]
    rows = []
    for s in substeps:
        tip_err = (states[s]["tip"] - ref["tip"]).norm(dim=1)
        node_err = (states[s]["x"] - ref["x"]).norm(dim=2).amax(dim=1)
        soak = run_soak(args.num_envs, args.soak_steps, device=args.device, seed=args.seed, config=_config(s))
        rows.append(
            {
                "substeps": s,
                "reference_substeps": finest,
                "tip_moved_mm_median": float(states[s]["moved"].median()),
                "tip_error_mm_median": float(tip_err.median()),
                "tip_error_mm_max": float(tip_err.max()),
                "node_error_mm_max": float(node_err.max()),
                "one_step_faults": int(states[s]["fault"].sum()),
                "soak_env_steps": soak.env_steps,
                "soak_faults": soak.faults,
                "soak_worst_penetration_mm": soak.worst_penetration_mm,
                "soak_episodes_finished": soak.episodes_finished,
                "jtip_roll_deg": jtip_roll_swing_deg(RodSolverConfig(substeps=s, **ROD_OPTIONS)),
                "raw_env_steps_per_s": raw_speed(s, args.num_envs, args.speed_steps, args.seed, args.device),
                "num_envs": args.num_envs,
                "device": args.device,
                "rod_options": dict(ROD_OPTIONS),
            }
        )
        r = rows[-1]
        print(
            f"substeps {s:3d}: tip moved median {r['tip_moved_mm_median']:.3f} mm, tip error vs {finest} "
            f"median {r['tip_error_mm_median']:.4f} max {r['tip_error_mm_max']:.4f} mm, "
            f"nodes max {r['node_error_mm_max']:.4f} mm; soak faults "
            f"{r['soak_faults']} / {r['soak_env_steps']} steps, worst penetration "
            f"{r['soak_worst_penetration_mm']:.3f} mm; J-tip roll {r['jtip_roll_deg']:.1f} deg of 144; "
            f"{r['raw_env_steps_per_s']:.0f} raw env steps/s",
            flush=True,
        )
        if args.json:
            atomic_write_text(args.json, json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
