"""Training throughput on this machine: exploration steps/s and updates/s of an algorithm.

    python scripts/bench_train.py --algo sac --num-envs 16 --steps 100 --updates 50 [--json out.json]
        [--override algo.agent.lstm_hidden_size=64 ...]

Collection runs the agent's exploring policy in the batched env (one patient, P01, to keep the
wall field small); updates run on a buffer filled by that collection. Results go to stdout as a
table (and JSON); record them in BENCHMARKS.md. Nothing here is asserted by tests.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl.collectors import Collector  # noqa: E402

from algos.registry import make_agent  # noqa: E402
from algos.replay import make_replay_buffer, sample_sequences, transitions_for_replay  # noqa: E402
from algos.training import compose_config, env_config_from_config, make_env  # noqa: E402
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--task", default=None, help="all or one task (default: the config's)")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16])
    parser.add_argument("--steps", type=int, default=100, help="collector steps per environment")
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=None, help="sub-trajectories per update")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--override", nargs="*", default=[], help="Hydra overrides, e.g. algo.agent.horizon=10")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    overrides = [f"algo={args.algo}", "env.patients=[P01]", "run_dir=unused", *args.override]
    if args.task is not None:
        overrides.append(f"task={args.task}")
    cfg = compose_config(overrides)
    batch_size = args.batch_size or cfg["algo"]["batch_size"]
    rows = []
    for num_envs in args.num_envs:
        torch.manual_seed(0)
        agent = make_agent(
            args.algo,
            cfg["algo"]["agent"],
            obs_dim=OBS_DIM,
            action_dim=ACTION_DIM,
            num_tasks=NUM_TASKS,
            device=args.device,
        )
        env = make_env(env_config_from_config(cfg), num_envs, args.device, 0, agent)
        buffer = make_replay_buffer(
            max(num_envs * args.steps, num_envs * agent.sequence_length),
            num_envs,
            agent.sequence_length,
            batch_size,
        )
        collector = Collector(env, agent.policy(explore=True), frames_per_batch=num_envs * args.steps, total_frames=-1)
        warm = next(iter(collector))  # first batch includes compilation and allocation
        start = time.perf_counter()
        batch = next(iter(collector))
        collect_s = time.perf_counter() - start
        collector.shutdown()
        buffer.extend(transitions_for_replay(warm, agent.recurrent_keys))
        buffer.extend(transitions_for_replay(batch, agent.recurrent_keys))
        agent.update(sample_sequences(buffer, agent.sequence_length))
        start = time.perf_counter()
        for _ in range(args.updates):
            agent.update(sample_sequences(buffer, agent.sequence_length))
        update_s = time.perf_counter() - start
        rows.append(
            {
                "algo": args.algo,
                "num_envs": num_envs,
                "env_steps_per_s": batch.numel() / collect_s,
                "updates_per_s": args.updates / update_s,
                "batch_size": batch_size,
                "sequence_length": agent.sequence_length,
                "device": args.device,
                "threads": torch.get_num_threads(),
            }
        )
    print(f"{'algo':>6} {'envs':>5} {'env steps/s':>12} {'updates/s':>10} {'batch':>6} {'T':>4}")
    for r in rows:
        print(
            f"{r['algo']:>6} {r['num_envs']:>5} {r['env_steps_per_s']:>12.1f} {r['updates_per_s']:>10.2f} "
            f"{r['batch_size']:>6} {r['sequence_length']:>4}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
