"""Algorithm name -> builder of an `Agent` (see `algos/agent.py`).

A builder is `build(config: dict, *, obs_dim, action_dim, num_tasks, device) -> Agent`, where
`config` is the `agent:` section of `configs/algo/<name>.yaml`. Builders are named by import path
and imported on first use, so running one algorithm never imports another's code.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from algos.agent import Agent

BUILDERS: dict[str, str] = {
    "sac": "algos.sac.agent:build_sac",
    "tdmpc2": "algos.tdmpc2.agent:build_tdmpc2_agent",
}


def available_algorithms() -> tuple[str, ...]:
    return tuple(sorted(BUILDERS))


def get_builder(name: str) -> Callable[..., Agent]:
    """The builder registered under `name`; raises ValueError naming the valid names."""
    if name not in BUILDERS:
        raise ValueError(f"unknown algorithm {name!r}; valid algorithms are {', '.join(available_algorithms())}")
    module_name, _, attribute = BUILDERS[name].partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def make_agent(
    name: str, config: dict[str, Any], *, obs_dim: int, action_dim: int, num_tasks: int, device="cpu"
) -> Agent:
    """Build the agent of algorithm `name` from its config section."""
    agent = get_builder(name)(dict(config), obs_dim=obs_dim, action_dim=action_dim, num_tasks=num_tasks, device=device)
    if not isinstance(agent, Agent):
        raise TypeError(f"builder of {name!r} returned {type(agent).__name__}, not an algos.agent.Agent")
    return agent


def checkpoint_task_names(payload: dict[str, Any]) -> tuple[str, ...]:
    """The task names a checkpoint's agent indexes by "task_index" (its task embedding's rows).

    Checkpoints written before tasks were indexed by their position in the run's task list (they
    have no `task_space` in their env config) indexed every run by the five shipped tasks.
    """
    from envs.tasks import TASK_NAMES, resolve_tasks

    env = payload.get("env_config") or {}
    if "task_space" not in env:
        return tuple(TASK_NAMES)
    if env["task_space"] is not None:
        return tuple(env["task_space"])
    return tuple(t.name for t in resolve_tasks(env["tasks"]))


def checkpoint_env_config(payload: dict[str, Any], **changes):
    """The checkpoint's environment settings (with `changes`), its "task_index" in the agent's indices."""
    from envs.config import EnvConfig

    env = dict(payload.get("env_config") or {})
    return EnvConfig.from_dict({**env, **changes, "task_space": checkpoint_task_names(payload)})


def agent_from_checkpoint(payload: dict[str, Any], device="cpu") -> Agent:
    """The trained agent of a checkpoint payload (`algos.checkpoint.load_checkpoint` of a
    `scripts/train.py` best.pt or latest.pt), built from its stored config, with its weights."""
    from envs.thrombonav_env import ACTION_DIM, OBS_DIM

    missing = [key for key in ("algo", "algo_config", "agent") if key not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}: not written by scripts/train.py")
    agent = make_agent(
        payload["algo"],
        payload["algo_config"],
        obs_dim=OBS_DIM,
        action_dim=ACTION_DIM,
        num_tasks=len(checkpoint_task_names(payload)),
        device=device,
    )
    agent.load_state_dict(payload["agent"])
    return agent
