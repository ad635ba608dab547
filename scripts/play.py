"""Play one episode and record it: an animated fluoroscopy GIF and a plot of the path length.

    python scripts/play.py --task A2L --patient P01 --controller scripted --out outputs/play
    python scripts/play.py --task A1 --controller random --steps 60 --no-augment
    python scripts/play.py --task A3R --checkpoint outputs/train/best.pt

The controller is uniform random actions, the privileged scripted controller (`envs.scripted`) or
oracle (sampling MPC over the simulator, `envs.oracle`),
or a trained agent loaded from a checkpoint of `algos.training` (deterministic policy). Success
looks like: `<out>/<task>_<patient>_<controller>.gif` showing the devices advancing in the
contrast-filled vessels toward the red target ring, and a `.png` of the path length to the target
over time, falling to the target radius when the episode succeeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from envs.anatomy.patients import list_patients
from envs.config import EnvConfig
from envs.io_utils import atomic_write_bytes
from envs.oracle import OracleConfig, SimulatorOracle
from envs.render import path_length_plot_png, record_episode, write_gif
from envs.scripted import ScriptedController
from envs.tasks import TASK_NAMES
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


def build(args):
    """(env, policy, label) for the chosen controller."""
    overrides = {"tasks": (args.task,), "patients": (args.patient,)}
    if args.no_augment:
        overrides["augment"] = False
    elif args.scale is not None:
        overrides["scale_range"] = (args.scale, args.scale)
    if args.checkpoint is not None:
        from algos.checkpoint import load_checkpoint
        from algos.registry import agent_from_checkpoint, checkpoint_env_config
        from algos.training import make_env

        payload = load_checkpoint(args.checkpoint)
        agent = agent_from_checkpoint(payload)
        agent.eval()
        env = make_env(checkpoint_env_config(payload, **overrides), 1, "cpu", args.seed, agent)
        return env, agent.policy(explore=False), payload["algo"]
    env = ThromboNavEnv(batch_size=[1], config=EnvConfig(**overrides), seed=args.seed)
    if args.controller == "scripted":
        return env, ScriptedController(env), "scripted"
    if args.controller == "oracle":
        return env, SimulatorOracle(env, OracleConfig(seed=args.seed)), "oracle"
    from algos.evaluation import RandomPolicy

    return env, RandomPolicy(ACTION_DIM, seed=args.seed), "random"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="A1", choices=TASK_NAMES)
    parser.add_argument("--patient", default="P01", choices=list_patients())
    parser.add_argument("--controller", default="scripted", choices=("random", "scripted", "oracle"))
    parser.add_argument(
        "--checkpoint", type=Path, default=None, help="a trained agent's .pt (overrides --controller)"
    )
    parser.add_argument("--seed", type=int, default=0, help="episode seed (episode 0 of this seed is played)")
    parser.add_argument("--steps", type=int, default=200, help="at most this many steps")
    parser.add_argument("--scale", type=float, default=None, help="fixed width = height scale in [0.5, 1.5]")
    parser.add_argument("--no-augment", action="store_true", help="unscaled anatomy (scale 1)")
    parser.add_argument("--fps", type=float, default=7.5, help="GIF frame rate (7.5 = real time)")
    parser.add_argument("--out", type=Path, default=Path("outputs/play"))
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    if args.scale is not None and args.no_augment:
        parser.error("--scale and --no-augment exclude each other")

    env, policy, label = build(args)
    import torch

    with torch.no_grad():
        recording = record_episode(env, policy, args.steps)
    stem = args.out / f"{args.task}_{args.patient}_{label}"
    write_gif(stem.with_suffix(".gif"), recording.frames, args.fps)
    outcome = "reached the target" if recording.success else "did not reach the target"
    title = f"{args.task} {args.patient} {label}: {outcome} in {recording.steps} steps"
    atomic_write_bytes(
        stem.with_suffix(".png"), path_length_plot_png(recording.time_s, recording.path_length_mm, title)
    )
    print(f"{title}; path length {recording.path_length_mm[0]:.1f} -> {recording.path_length_mm[-1]:.1f} mm")
    print(f"wrote {stem.with_suffix('.gif')} ({len(recording.frames)} frames) and {stem.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
