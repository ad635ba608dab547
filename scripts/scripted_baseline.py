"""Success of a privileged controller per task and patient: the ceiling that shows the tasks can be solved.

    python scripts/scripted_baseline.py --episodes 8 --tasks A2L A2R A3L A3R --patients P01 P05 \\
        --num-envs 8 --no-augment [--controller oracle|scripted] [--json PATH]

`oracle` (the default, the best) is sampling MPC over the true simulator (`envs.oracle`); `scripted`
is the rule-based controller it builds on (`envs.scripted`). Each task runs in its own batch, its
episodes drawn from `--seed` under the balanced schedule, so every patient gets its turn
(`--episodes` per task, spread evenly over `--patients`). Prints per task the success rate, how the
failures ended (`envs.outcomes`: wrong branch, stalled, folded, out of time, fault), the mean
procedure time of successful episodes, the path ratio and the tip forces, then successes per task
and patient; `--json PATH` also writes them. Success looks like A1 near 100% and, with the oracle,
the branch-selecting tasks near it too.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from algos.evaluation import group_records, run_episodes, summarise
from envs.anatomy.patients import list_patients
from envs.config import EnvConfig
from envs.io_utils import atomic_write_text
from envs.oracle import OracleConfig, SimulatorOracle
from envs.outcomes import OUTCOMES
from envs.scripted import ScriptedController
from envs.tasks import TASK_NAMES
from envs.thrombonav_env import ThromboNavEnv

CONTROLLERS = ("oracle", "scripted")


def make_controller(name: str, env: ThromboNavEnv, seed: int):
    if name == "oracle":
        return SimulatorOracle(env, OracleConfig(seed=seed))
    if name == "scripted":
        return ScriptedController(env)
    raise ValueError(f"controller {name!r} is unknown; valid: {', '.join(CONTROLLERS)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--controller", default="oracle", choices=CONTROLLERS)
    parser.add_argument("--episodes", type=int, default=16, help="episodes per task")
    parser.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    parser.add_argument("--patients", nargs="+", default=["P01"], choices=[*list_patients(), "all"])
    parser.add_argument("--num-envs", type=int, default=16, help="environments stepped as one batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:N] (the oracle's rollouts run there too)")
    parser.add_argument("--no-augment", action="store_true", help="no width/height scaling of the anatomy")
    parser.add_argument("--max-steps", type=int, default=None, help="episode step budget (default: the paper's 200)")
    parser.add_argument("--substeps", type=int, default=None, help="rod sub-steps per step (fidelity studies)")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    if "all" in args.patients:
        args.patients = list(list_patients())
    if args.episodes < 1 or args.num_envs < 1:
        parser.error("--episodes and --num-envs must be >= 1")
    for flag in ("substeps", "max_steps"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1, got {value}")

    results, per_patient = {}, {}
    failures = [name for name in OUTCOMES if name != "success"]
    names = ("episodes", "success", *failures, "time_s", "path_ratio", "tip_N", "peak_N")
    print(f"{args.controller} controller, seed {args.seed}, patients {' '.join(args.patients)}")
    print("task  " + " ".join(f"{name[:12]:>12s}" for name in names), flush=True)
    for task in args.tasks:
        options = {"max_steps": args.max_steps} if args.max_steps is not None else {}
        config = EnvConfig(
            tasks=(task,),
            patients=tuple(args.patients),
            augment=not args.no_augment,
            episode_schedule="balanced",
            **options,
        )
        if args.substeps is not None:
            config = config.with_rod(substeps=args.substeps)
        env = ThromboNavEnv(
            batch_size=[min(args.num_envs, args.episodes)], device=args.device, config=config, seed=args.seed
        )
        started = time.monotonic()
        records, _ = run_episodes(env, make_controller(args.controller, env, args.seed), args.episodes, args.seed)
        summary = summarise(records)[task]
        summary["wall_time_s"] = time.monotonic() - started
        results[task] = summary
        per_patient[task] = {
            patient: sum(r["episode_success"] > 0.5 for r in group) / len(group)
            for patient, group in group_records(records, by="patient").items()
        }
        cells = [f"{int(summary['episodes']):12d}", f"{summary['success_rate']:12.1%}"]
        cells += [f"{summary[f'{name}_rate']:12.1%}" for name in failures]
        cells += [f"{summary[key]:12.3f}" for key in ("procedure_time_s", "path_ratio", "mean_tip_force_n")]
        cells.append(f"{summary['peak_tip_force_n']:12.2f}")
        print(f"{task:5s} " + " ".join(cells), flush=True)
    print("\nsuccess per task and patient")
    print("task  " + " ".join(f"{p:>5s}" for p in args.patients))
    for task, rates in per_patient.items():
        print(f"{task:5s} " + " ".join(f"{rates.get(p, float('nan')):5.0%}" for p in args.patients))
    if args.json is not None:
        payload = {
            "controller": args.controller,
            "patients": args.patients,
            "seed": args.seed,
            "device": args.device,
            "augment": not args.no_augment,
            "substeps": config.rod.substeps,
            "tasks": results,
            "per_patient_success": per_patient,
        }
        atomic_write_text(args.json, json.dumps(payload, indent=2, allow_nan=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
