"""Training throughput on this machine: exploration steps/s and updates/s of an algorithm.

    python scripts/bench_train.py --algo sac --num-envs 16 --steps 100 --updates 50 [--json out.json]
        [--compile] [--compile-mode reduce-overhead] [--replay-device cpu cuda] [--replay-fill 500000]
        [--override algo.agent.lstm_hidden_size=64 ...]

Collection runs the agent's exploring policy in the batched env (one patient, P01, to keep the
wall field small); updates run on a buffer filled by that collection. With --compile the same
agent is also built with `algo.agent.compile=true` (`algos/compiling.py`) and both variants are
measured side by side at every E, in the same environment and on the same replay data. With
--replay-device cpu cuda each is also measured with the replay in host memory and in GPU memory
(`replay.device`, `algos.replay.choose_replay_device`; default auto, as training). CUDA is
synchronised before every clock read; the first collection batch and the first updates
(allocation, compilation, CUDA-graph recording) are not timed. Results go to stdout as a table
(and JSON); record them in BENCHMARKS.md. Nothing here is asserted by tests.
"""

import argparse
import json

import torch

from algos.benchmarking import time_agent_phases, wall_clock
from algos.registry import make_agent
from algos.replay import make_replay_buffer, replay_device_for, sample_sequences
from algos.training import compose_config, env_config_from_config, make_env
from envs.io_utils import atomic_write_text
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM

WARMUP_UPDATES = 3  # compiled: the first calls compile and record CUDA graphs


def measure(agent, env, args, batch_size: int, device: torch.device, replay_setting: str) -> dict:
    """Collector steps/s with the exploring policy, then updates/s on what it collected.

    With `args.replay_fill` the buffer is filled to that many transitions by repeating the first
    collected batch, so that sampling gathers from a buffer of a real run's size.
    """
    num_envs = env.batch_size[0]
    capacity = max(2 * num_envs * args.steps, num_envs * agent.sequence_length, args.replay_fill)
    replay_device, note = replay_device_for(replay_setting, "memory", env, capacity, agent.recurrent_keys)
    print(note)
    buffer = make_replay_buffer(capacity, num_envs, agent.sequence_length, batch_size, device=replay_device)
    clock = wall_clock(device)
    phases = time_agent_phases(
        env,
        agent,
        buffer,
        steps_per_env=args.steps,
        updates_per_batch=args.updates,
        warmup_updates=WARMUP_UPDATES,
        fill_to=args.replay_fill,
        replay_device=replay_device,
        clock=clock,
    )
    # the sampling alone (replay gather, and the copy to the agent's device)
    sample_s = clock(lambda: [sample_sequences(buffer, agent.sequence_length).to(device) for _ in range(args.updates)])
    return {
        "env_steps_per_s": phases.collect_steps_per_s,
        "updates_per_s": phases.updates_per_s,
        "sample_ms": 1e3 * sample_s / args.updates,
        "replay_device": replay_device.type,
    }


def _print_ratios(rows: list[dict], field: str, base: str, other: str | None) -> None:
    """Side-by-side ratios (other / base) of rows that differ only in `field`."""
    if other is None:
        return

    def key(r):
        return tuple(v for k, v in r.items() if k not in (field, "env_steps_per_s", "updates_per_s", "sample_ms"))

    bases = {key(r): r for r in rows if str(r[field]) == base}
    for r in rows:
        b = bases.get(key(r))
        if str(r[field]) == other and b is not None:
            print(
                f"{field} {other} / {base} at E = {r['num_envs']} ({r['variant']}, replay {r['replay_device']}): "
                f"env steps/s {r['env_steps_per_s'] / b['env_steps_per_s']:.2f}x, "
                f"updates/s {r['updates_per_s'] / b['updates_per_s']:.2f}x, "
                f"sampling time {r['sample_ms'] / b['sample_ms']:.2f}x"
            )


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
    parser.add_argument(
        "--replay-device", nargs="+", default=["auto"], help="where replay lives (auto, cpu, cuda): one row each"
    )
    parser.add_argument(
        "--replay-fill", type=int, default=0, help="fill the replay to this many transitions (a real run's size)"
    )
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
            for replay_setting in args.replay_device:
                speed = measure(agent, env, args, batch_size, device, replay_setting)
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
    print(
        f"{'algo':>6} {'variant':>9} {'envs':>5} {'replay':>7} {'env steps/s':>12} {'updates/s':>10} "
        f"{'sample ms':>10} {'batch':>6} {'T':>4}"
    )
    for r in rows:
        print(
            f"{r['algo']:>6} {r['variant']:>9} {r['num_envs']:>5} {r['replay_device']:>7} "
            f"{r['env_steps_per_s']:>12.1f} {r['updates_per_s']:>10.2f} {r['sample_ms']:>10.2f} {r['batch_size']:>6} "
            f"{r['sequence_length']:>4}"
        )
    _print_ratios(rows, "variant", "eager", "compiled")
    _print_ratios(rows, "replay_device", "cpu", "cuda" if device.type == "cuda" else None)
    if args.json:
        atomic_write_text(args.json, json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
