"""Trajectory datasets from a trained agent or a demonstrator (what `scripts/collect.py` runs).

The paper (Robertshaw et al. 2025, "Training and evaluation") evaluates each single-task SAC
agent for 250 episodes, records the trajectories, and seeds the replay buffers of the multi-task
agents with them. Here a checkpoint's agent runs on fixed episodes and the transitions are saved
with `algos.replay.save_trajectory_dataset` (version, dimensions, the producing config, checksums).
A demonstrator (`DEMONSTRATORS`: the privileged oracle or scripted controller, `algos.baselines`)
can record the episodes instead, on the checkpoint's tasks and patients: demonstrations that
reach the target on every task, where a short single-task run reaches few.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from algos.baselines import baseline_policy
from algos.checkpoint import load_checkpoint
from algos.evaluation import RandomPolicy, run_episodes, summarise
from algos.registry import agent_from_checkpoint, checkpoint_env_config
from algos.replay import (
    DATASET_META,
    SEGMENT_END_KEY,
    TRANSITION_KEYS,
    DatasetError,
    save_trajectory_dataset,
)
from algos.training import make_env
from envs.thrombonav_env import ACTION_DIM, OBS_DIM

#: Who records the episodes: the checkpoint's own agent, or a privileged controller.
DEMONSTRATORS = ("agent", "oracle", "scripted")


def collect_dataset(
    checkpoint: str | Path,
    out: str | Path,
    episodes: int,
    num_envs: int = 16,
    seed: int = 2024,
    explore: bool = False,
    device: str = "cpu",
    random_actions: bool = False,
    demonstrator: str = "agent",
) -> dict[str, Any]:
    """Run the checkpoint's agent (random actions, or a `demonstrator` on the checkpoint's tasks
    and patients) for `episodes` episodes and write the dataset.

    Returns the per-task summary, the per-episode records (`algos.evaluation.run_episodes`), the
    number of transitions written and the dataset path.
    """
    if demonstrator not in DEMONSTRATORS:
        raise ValueError(f"demonstrator = {demonstrator!r} is invalid; must be one of {DEMONSTRATORS}")
    if demonstrator != "agent" and random_actions:
        raise ValueError(f"give random_actions or demonstrator = {demonstrator!r}, not both")
    if (Path(out) / DATASET_META).exists():
        raise DatasetError(f"{out}: a dataset already exists here; choose another path")
    payload = load_checkpoint(checkpoint)
    agent = agent_from_checkpoint(payload, device)
    env_config = checkpoint_env_config(payload)
    env = make_env(env_config, num_envs, device, seed, agent)
    if demonstrator != "agent":
        policy = baseline_policy(demonstrator, env.base_env, seed)
    else:
        policy = RandomPolicy(ACTION_DIM, seed) if random_actions else agent.policy(explore=explore)
    keys = [k for k in TRANSITION_KEYS if k != SEGMENT_END_KEY] + list(agent.recurrent_keys)
    records, transitions = run_episodes(env, policy, episodes, seed, record_keys=keys)
    config = {
        "checkpoint": str(checkpoint),
        "algo": payload["algo"],
        "algo_config": payload["algo_config"],
        "env_config": payload["env_config"],
        "trained_env_steps": payload["counters"]["env_steps"],
        "episodes": episodes,
        "num_envs": num_envs,
        "seed": seed,
        "explore": explore,
        "random_actions": random_actions,
        "demonstrator": demonstrator,
    }
    task_names = env.base_env.task_names
    save_trajectory_dataset(out, transitions, OBS_DIM, ACTION_DIM, len(task_names), _jsonable(config), task_names)
    return {
        "summary": summarise(records),
        "records": records,
        "transitions": int(transitions.shape[0]),
        "out": str(out),
    }


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, int | float | str | bool) or value is None:
        return value
    return str(value)
