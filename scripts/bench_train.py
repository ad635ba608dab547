"""Training throughput on this machine: exploration steps/s and updates/s of an algorithm.

    python scripts/bench_train.py --algo sac --num-envs 16 --steps 100 --updates 50 [--json out.json]
        [--compile] [--compile-mode reduce-overhead] [--override algo.agent.lstm_hidden_size=64 ...]

Collection runs the agent's exploring policy in the batched env (one patient, P01, to keep the
wall field small); updates run on a buffer filled by that collection. With --compile the same
agent is also built with `algo.agent.compile=true` (`algos/compiling.py`) and both variants are
measured side by side at every E, in the same environment and on the same replay data. CUDA is
synchronised before every clock read; the first collection batch and the first updates
(allocation, compilation, CUDA-graph recording) are not timed. Results go to stdout as a table
(and JSON); record them in BENCHMARKS.md. Nothing here is asserted by tests.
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
from envs.io_utils import atomic_write_text  # noqa: E402
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM  # noqa: E402

WARMUP_UPDATES = 3  # compiled: the first calls compile and record CUDA graphs


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(agent, env, args, batch_size: int, device: torch.device) -> dict:
    """Collector steps/s with the exploring policy, then updates/s on what it collected."""
    num_envs = env.batch_size[0]
    buffer = make_replay_buffer(
        max(2 * num_envs * args.steps, num_envs * agent.sequence_length), num_envs, agent.sequence_length, batch_size
    )
    collector = Collector(env, agent.policy(explore=True), frames_per_batch=num_envs * args.steps, total_frames=-1)
    batches = iter(collector)
    warm = next(batches)  # first batch includes compilation and allocation
    sync(device)
    start = time.perf_counter()
    batch = next(batches)
    sync(device)
    collect_s = time.perf_counter() - start
    collector.shutdown(close_env=False)  # the env is used again
    for data in (warm, batch):
        buffer.extend(transitions_for_replay(data, agent.recurrent_keys).to("cpu"))
    for _ in range(WARMUP_UPDATES):
        agent.update(sample_sequences(buffer, agent.sequence_length))
    sync(device)
    start = time.perf_counter()
    for _ in range(args.updates):
        agent.update(sample_sequences(buffer, agent.sequence_length))
    sync(device)
    update_s = time.perf_counter() - start
    return {"env_steps_per_s": batch.numel() / collect_s, "updates_per_s": args.updates / update_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--task", default=None, help="all or one task (default: the config's)")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16])
    parser.add_argument("--steps", type=int, default=100, help="collector steps per environment")
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=None, help="sub-trajectories per update")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile", action="store_true", help="also measure the compiled agent, side by side")
    parser.add_argument("--compile-mode", default="default", help="e.g. reduce-overhead (CUDA graphs)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (1 on a shared CPU)")
    parser.add_argument("--override", nargs="*", default=[], help="Hydra overrides, e.g. algo.agent.horizon=10")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    overrides = [f"algo={args.algo}", "env.patients=[P01]", "run_dir=unused", *args.override]
    if args.task is not None:
        overrides.append(f"task={args.task}")
    cfg = compose_config(overrides)
    batch_size = args.batch_size or cfg["algo"]["batch_size"]
    variants = {"eager": {**cfg["algo"]["agent"], "compile": False}}
    if args.compile:
        variants["compiled"] = {**cfg["algo"]["agent"], "compile": True, "compile_mode": args.compile_mode}
    rows = []
    for num_envs in args.num_envs:
        env = None
        for variant, agent_config in variants.items():
            torch.manual_seed(0)
            agent = make_agent(
                args.algo, agent_config, obs_dim=OBS_DIM, action_dim=ACTION_DIM, num_tasks=NUM_TASKS, device=device
            )
            if env is None:  # one environment for both variants (their recurrent-state primers are alike)
                env = make_env(env_config_from_config(cfg), num_envs, args.device, 0, agent)
            speed = measure(agent, env, args, batch_size, device)
            rows.append(
                {
                    "algo": args.algo,
                    "variant": variant,
                    "num_envs": num_envs,
                    **speed,
                    "batch_size": batch_size,
                    "sequence_length": agent.sequence_length,
                    "device": args.device,
                    "threads": torch.get_num_threads(),
                }
            )
        env.close()
    print(f"{'algo':>6} {'variant':>9} {'envs':>5} {'env steps/s':>12} {'updates/s':>10} {'batch':>6} {'T':>4}")
    for r in rows:
        print(
            f"{r['algo']:>6} {r['variant']:>9} {r['num_envs']:>5} {r['env_steps_per_s']:>12.1f} "
            f"{r['updates_per_s']:>10.2f} {r['batch_size']:>6} {r['sequence_length']:>4}"
        )
    if args.compile:
        for eager, compiled in zip(rows[::2], rows[1::2], strict=True):
            print(
                f"compiled / eager at E = {eager['num_envs']}: env steps/s "
                f"{compiled['env_steps_per_s'] / eager['env_steps_per_s']:.2f}x, "
                f"updates/s {compiled['updates_per_s'] / eager['updates_per_s']:.2f}x"
            )
    if args.json:
        atomic_write_text(args.json, json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
