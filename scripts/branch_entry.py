"""Branch-entry check: can the J-tip enter each take-off the tasks use, and over which rotations?

    python scripts/branch_entry.py [--patients P01 P02 ...] [--rolls 8] [--json PATH]

This separates the physics and the anatomy from any controller. For every patient and every
take-off the tasks pass (aortic arch -> brachiocephalic trunk, brachiocephalic -> right CCA, arch
(or the brachiocephalic, in a bovine arch) -> left CCA, and the ICAs at both carotid
bifurcations), one batch of environments starts with the wire tip `--before-mm` before the
take-off on the parent's centreline, turns the J-tip in place until its bend points `--rolls`
evenly spaced angles away from the branch's direction (angle 0: straight into it), then pushes
the wire at `--push` of full speed for `--push-steps` steps with the catheter held. An
environment entered if its tip reached the branch (or a vessel beyond it) at any step of the push.
Prints, per take-off, the patients' entry counts and the rotations that entered; success looks
like most take-offs entered from the rotations near 0 in every patient.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from envs.anatomy.patients import list_patients, load_patient
from envs.anatomy.vasculature import VasculatureError
from envs.config import EnvConfig
from envs.io_utils import atomic_write_text
from envs.scripted import ScriptedConfig, signed_angle
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv

#: (name, child vessel) of the take-offs the five tasks pass; the parent is the child's own.
TAKE_OFFS = (
    ("BCT", "brachiocephalic_trunk"),
    ("RCCA", "right_common_carotid"),
    ("LCCA", "left_common_carotid"),
    ("RICA", "right_internal_carotid"),
    ("LICA", "left_internal_carotid"),
)
#: How far into the branch its direction is measured, mm.
BRANCH_DIRECTION_MM = 10.0
#: Aiming: the J-tip is turned at most this many steps, and counts as aimed within this angle.
AIM_STEPS, AIM_TOLERANCE_DEG = 12, 10.0


def start_window(patient, child: str, before_mm: float) -> tuple[str, tuple[float, float]] | None:
    """(parent, arc fraction window) putting the start `before_mm` (+-2 mm) before `child`'s take-off."""
    parent = patient.vessels[child].parent
    points = patient.vessels[parent].points_mm
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    at = arc[int(np.argmin(np.linalg.norm(points - patient.vessels[child].points_mm[0], axis=1)))]
    lo, hi = (at - before_mm - 2.0) / arc[-1], (at - before_mm + 2.0) / arc[-1]
    return (parent, (lo, hi)) if lo > 0 else None


def branch_direction(patient, child: str, scale: torch.Tensor) -> torch.Tensor:
    """Unit direction (3,) from the branch's first point to the point BRANCH_DIRECTION_MM along it, scaled."""
    points = patient.vessels[child].points_mm
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    ahead = points[min(int(np.searchsorted(arc, BRANCH_DIRECTION_MM)), len(points) - 1)] - points[0]
    width, height = (float(s) for s in scale)
    d = torch.as_tensor(ahead * np.array([width, width, height]))
    return d / torch.linalg.norm(d)


def check_take_off(patient_id: str, name: str, child: str, args) -> dict | None:
    patient = load_patient(patient_id)
    window = start_window(patient, child, args.before_mm) if child in patient.vessels else None
    if window is None:
        return None
    parent, (lo, hi) = window
    task = {"name": f"entry_{name}", "start": parent, "target": child, "start_window": [lo, hi]}
    config = EnvConfig(tasks=(task,), patients=(patient_id,), augment=False, max_steps=10_000)
    n = args.rolls
    try:
        env = ThromboNavEnv(batch_size=[n], config=config, seed=args.seed)
    except VasculatureError:  # the start window lies in the parent's parent's lumen (a short trunk)
        return None
    env.reset()
    sim = env.sim
    aim = ScriptedConfig()
    tip, bend, shaft = sim.model.num_nodes - 1, sim.wire_node(aim.bend_back_mm), sim.wire_node(aim.shaft_back_mm)
    rolls = torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
    direction = branch_direction(patient, child, sim.scale[0]).expand(n, 3)
    names = patient.vessel_names
    offset = int(sim.paths.packed.patient_vessel_offset[0])
    subtree = {v for v in names if child in patient.ancestry(v)}

    def step(action: torch.Tensor) -> np.ndarray:
        env.step(TensorDict({"action": action.float()}, batch_size=[n]))
        vessel, _ = sim.paths.project(sim.wire_tip().numpy(), np.zeros(n, dtype=np.int64), sim.scale.double().numpy())
        return np.array([names[int(v) - offset] in subtree for v in vessel])

    def roll_error() -> torch.Tensor:
        x = sim.x
        tangent = x[:, bend] - x[:, shaft]
        tangent = tangent / torch.linalg.norm(tangent, dim=1, keepdim=True)
        # the branch direction turned by each roll about the shaft
        d = direction - (direction * tangent).sum(1, keepdim=True) * tangent
        wanted = d * torch.cos(rolls)[:, None] + torch.linalg.cross(tangent, d, dim=1) * torch.sin(rolls)[:, None]
        return signed_angle(x[:, tip] - x[:, bend], wanted, tangent)

    entered = np.zeros(n, dtype=bool)
    for _ in range(AIM_STEPS):  # turn in place (the wire's rotation is 24 deg per step at full rate)
        error = roll_error()
        if (error.abs() < math.radians(AIM_TOLERANCE_DEG)).all():
            break
        action = torch.zeros(n, ACTION_DIM, dtype=torch.float64)
        action[:, 3] = (error / math.radians(24.0)).clamp(-1.0, 1.0)
        entered |= step(action)
    aimed = np.degrees(roll_error().abs().numpy())
    push = torch.zeros(n, ACTION_DIM, dtype=torch.float64)
    push[:, 2] = args.push
    for _ in range(args.push_steps):
        entered |= step(push)
    env.close()
    return {
        "patient": patient_id,
        "take_off": name,
        "parent": parent,
        "rolls_deg": np.degrees(rolls.numpy()).round(1).tolist(),
        "aim_error_deg": aimed.round(1).tolist(),
        "entered": entered.tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--patients", nargs="+", default=list(list_patients()), choices=list_patients())
    parser.add_argument("--rolls", type=int, default=8, help="J-tip rotations tried, evenly spaced")
    parser.add_argument("--before-mm", type=float, default=6.0, help="start this far before the take-off, mm")
    parser.add_argument("--push", type=float, default=0.5, help="wire speed of the push, a fraction of full")
    parser.add_argument("--push-steps", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.rolls < 1 or args.push_steps < 1 or not 0 < args.push <= 1 or args.before_mm <= 0:
        parser.error("--rolls and --push-steps must be >= 1, --push in (0, 1] and --before-mm > 0")
    results = []
    print(f"{'take-off':9s}" + " ".join(f"{p:>5s}" for p in args.patients) + "   rolls entered (deg, all patients)")
    for name, child in TAKE_OFFS:
        cells, rolls_in = [], []
        for patient_id in args.patients:
            result = check_take_off(patient_id, name, child, args)
            if result is None:
                cells.append("  n/a")
                continue
            results.append(result)
            cells.append(f"{sum(result['entered'])}/{args.rolls}".rjust(5))
            rolls_in += [r for r, e in zip(result["rolls_deg"], result["entered"], strict=True) if e]
        counts = {r: rolls_in.count(r) for r in sorted(set(rolls_in))}
        listed = ", ".join(f"{r:g}: {c}" for r, c in counts.items())
        print(f"{name:9s}" + " ".join(cells) + f"   {listed}", flush=True)
    if args.json is not None:
        payload = {"args": {**vars(args), "json": str(args.json)}, "results": results}
        atomic_write_text(args.json, json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
