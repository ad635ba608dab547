"""A trained TD-MPC2's world model against real episodes: reward, termination, consistency, Q vs return.

    python scripts/diagnose_tdmpc2.py RUN/checkpoints/best.pt [--episodes 200] [--num-envs 10] [--json out.json]

Runs the agent (deterministic, as evaluated) on the final evaluation's fixed episodes (the balanced
schedule of the checkpoint's patients and tasks, `--seed`), records the transitions, and prints per
task what `algos.tdmpc2.diagnostics` measures.
"""

import argparse
import json
from pathlib import Path

from algos.evaluation import run_episodes
from algos.registry import agent_from_checkpoint
from algos.replay import SEGMENT_END_KEY, TRANSITION_KEYS
from algos.study.episodes import evaluation_env_config, load_agent_sources
from algos.tdmpc2.diagnostics import world_model_diagnostics
from algos.training import make_env
from envs.io_utils import atomic_write_text

COLUMNS = (
    ("reward_mae", "reward MAE"),
    ("reward_mae_at_termination", "at target"),
    ("consistency_1_step", "consist. 1"),
    ("consistency_horizon", "consist. H"),
    ("termination_bce", "term. BCE"),
    ("termination_p_at_terminations", "p(term) at term."),
    ("termination_p_elsewhere", "p(term) else"),
    ("q_mean", "Q"),
    ("return_mean", "return"),
    ("q_minus_return_terminated", "Q-G (term.)"),
    ("q_return_correlation_terminated", "corr (term.)"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1000003)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    for name in ("episodes", "num_envs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} = {getattr(args, name)} is invalid; must be an int >= 1")
    (source,) = load_agent_sources([str(args.checkpoint)])
    if source.payload["algo"] != "tdmpc2":
        parser.error(f"{args.checkpoint} is a {source.payload['algo']} agent; this diagnoses TD-MPC2's world model")
    agent = agent_from_checkpoint(source.payload)
    env = make_env(source.env_config(evaluation_env_config([source])), args.num_envs, "cpu", args.seed, agent)
    keys = [k for k in TRANSITION_KEYS if k != SEGMENT_END_KEY]
    records, transitions = run_episodes(env, agent.policy(explore=False), args.episodes, args.seed, record_keys=keys)
    result = world_model_diagnostics(agent, records, transitions)
    print(f"{'task':>5} {'episodes':>8} " + " ".join(f"{title:>16}" for _, title in COLUMNS))
    for group, metrics in result.items():
        cells = " ".join(f"{metrics[key]:>16.4f}" for key, _ in COLUMNS)
        print(f"{group:>5} {int(metrics['episodes']):>8} {cells}")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps({"checkpoint": str(args.checkpoint), "diagnostics": result}, indent=1))


if __name__ == "__main__":
    main()
