"""Data-parallel scaling: exploration steps/s and DDP updates/s at 1, 2, 4, 8 ranks (GPUs or CPU processes).

    python scripts/bench_distributed.py --algo sac --nproc 1 2 4 8 --device cuda [--num-envs 64]
        [--steps 50] [--updates 50] [--batch-size 32] [--threads 1] [--json out.json] [--override ...]

Weak scaling, as a data-parallel run grows: each rank keeps `--num-envs` environments and a
`--batch-size` part of every batch (per rank), so N ranks collect N times the transitions and
train on N times the batch per update. Each N starts N local ranks (`algos.distributed.launching.launch_local`,
torchrun's machinery; NCCL for CUDA with NVLink multicast off, gloo for CPU), and each rank times the
same work as scripts/bench_train.py between barriers: one collector batch from its environments
(one patient, P01), then `--updates` DDP updates on its replay shard. The table gives the totals
over ranks and the efficiency against one rank; record it in BENCHMARKS.md. Nothing here is
asserted by tests.
"""

import argparse
import json
from pathlib import Path

import torch

from algos.benchmarking import barrier_clock, time_agent_phases
from algos.distributed.group import init_data_parallel
from algos.distributed.launching import launch_local
from algos.registry import make_agent
from algos.replay import make_replay_buffer
from algos.training import compose_config, env_config_from_config, make_env
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM


def bench_rank(options: dict) -> dict:
    """One rank's share of the measurement (run in every rank)."""
    torch.set_num_threads(options["threads"])
    dp = init_data_parallel({"backend": "auto"}, options["device"])
    try:
        cfg = compose_config(options["overrides"])
        torch.manual_seed(0)
        agent = make_agent(
            options["algo"],
            cfg["algo"]["agent"],
            obs_dim=OBS_DIM,
            action_dim=ACTION_DIM,
            num_tasks=NUM_TASKS,
            device=dp.device,
        )
        num_envs, steps = options["num_envs"], options["steps"]
        env = make_env(env_config_from_config(cfg), num_envs, dp.device, dp.seed(0), agent)
        sequence_length = agent.sequence_length
        buffer = make_replay_buffer(
            max(num_envs * steps * 2, num_envs * sequence_length), num_envs, sequence_length, options["batch_size"]
        )
        dp.wrap(agent)
        phases = time_agent_phases(
            env,
            agent,  # its first, untimed update also makes DDP's first bucket rebuild
            buffer,
            steps_per_env=steps,
            updates_per_batch=options["updates"],
            warmup_updates=1,
            clock=barrier_clock(dp, dp.device),
        )
        env.close()
        collect_s, update_s = phases.collect_s, phases.update_s
        return {
            "world_size": dp.world_size,
            "backend": dp.backend or "none",
            "env_steps_per_s": dp.world_size * num_envs * steps / collect_s,
            "updates_per_s": options["updates"] / update_s,
            "samples_per_s": options["updates"] * options["batch_size"] * dp.world_size / update_s,
        }
    finally:
        dp.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--nproc", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--num-envs", type=int, default=16, help="environments per rank")
    parser.add_argument("--steps", type=int, default=50, help="collector steps per environment")
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=None, help="sub-trajectories per update, per rank")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per rank")
    parser.add_argument("--device", default="cpu", help="cpu (gloo) or cuda (NCCL, one GPU per rank)")
    parser.add_argument("--override", nargs="*", default=[], help="Hydra overrides, e.g. algo.agent.horizon=10")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    overrides = [f"algo={args.algo}", "env.patients=[P01]", "run_dir=unused", *args.override]
    batch_size = args.batch_size or compose_config(overrides)["algo"]["batch_size"]
    options = {
        "algo": args.algo,
        "overrides": overrides,
        "num_envs": args.num_envs,
        "steps": args.steps,
        "updates": args.updates,
        "batch_size": batch_size,
        "threads": args.threads,
        "device": args.device,
    }
    rows = []
    for nproc in args.nproc:
        row = launch_local(bench_rank, nproc, options)[0]
        rows.append({**row, "algo": args.algo, "num_envs_per_rank": args.num_envs, "batch_per_rank": batch_size})
    base = rows[0]
    header = ("algo", "ranks", "backend", "env steps/s", "eff", "updates/s", "samples/s", "eff")
    print(" ".join(f"{name:>{width}}" for name, width in zip(header, (6, 5, 7, 12, 5, 10, 10, 5), strict=True)))
    for r in rows:
        steps_eff = r["env_steps_per_s"] / (base["env_steps_per_s"] * r["world_size"] / base["world_size"])
        samples_eff = r["samples_per_s"] / (base["samples_per_s"] * r["world_size"] / base["world_size"])
        r.update(env_steps_efficiency=steps_eff, samples_efficiency=samples_eff)
        print(
            f"{r['algo']:>6} {r['world_size']:>5} {r['backend']:>7} {r['env_steps_per_s']:>12.1f} {steps_eff:>5.2f} "
            f"{r['updates_per_s']:>10.2f} {r['samples_per_s']:>10.1f} {samples_eff:>5.2f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
