"""Policies that learn nothing: the yardsticks beside which every agent is reported.

- "random": uniform random actions (the paper's implicit floor; weak on these tasks).
- "push": the best constant forward action without rotation, [catheter, 0, guidewire, 0], picked
  from `PUSH_CANDIDATES` by success on *training* episodes (drawn as training draws them, from a
  seed of its own), never on the evaluation episodes. A push cannot steer, so an agent that does
  not beat it on a branch-selecting task has not learned to select the branch.
- "scripted": the privileged rule-based controller (`envs.scripted`).
- "oracle": sampling MPC over the true simulator (`envs.oracle`), the privileged ceiling.

The privileged two read simulator state that no agent sees; they say what can be reached, not
what a policy from observations should reach.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from algos.evaluation import RandomPolicy, run_episodes
from envs.config import EnvConfig
from envs.oracle import OracleConfig, SimulatorOracle
from envs.scripted import ScriptedController
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv

BASELINES = ("random", "push", "scripted", "oracle")
#: Constant actions the push is chosen from: catheter speed x guidewire speed, no rotation.
PUSH_CANDIDATES: tuple[tuple[float, float, float, float], ...] = tuple(
    (c, 0.0, w, 0.0) for c in (0.0, 0.3, 0.6, 1.0) for w in (0.5, 1.0)
)
#: The seed of the episodes the push is chosen on (not an evaluation seed).
PUSH_SELECTION_SEED = 7


class ConstantPolicy(TensorDictModuleBase):
    """The same action in every environment at every step."""

    in_keys: list = []
    out_keys: list = ["action"]

    def __init__(self, action: Sequence[float]) -> None:
        super().__init__()
        action = torch.as_tensor([float(a) for a in action], dtype=torch.float32)
        if action.shape != (ACTION_DIM,) or not torch.isfinite(action).all() or action.abs().max() > 1.0:
            raise ValueError(f"a constant action must be {ACTION_DIM} finite values in [-1, 1], got {action.tolist()}")
        self.action = action

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        tensordict.set("action", self.action.to(tensordict.device).expand(*batch, ACTION_DIM).clone())
        return tensordict


def choose_push(
    config: EnvConfig,
    episodes: int = 50,
    num_envs: int = 50,
    device: str = "cpu",
    seed: int = PUSH_SELECTION_SEED,
    candidates: Sequence[Sequence[float]] = PUSH_CANDIDATES,
) -> tuple[tuple[float, ...], dict[str, float]]:
    """The push with the highest mean success (then path ratio) over `episodes` training episodes
    of `config` (its training schedule and augmentation; the balanced or evaluation settings are
    replaced by the random schedule), and every candidate's success rate by name."""
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes = {episodes!r} is invalid; must be an int >= 1")
    if not candidates:
        raise ValueError("candidates is empty; give at least one constant action")
    training = dataclasses.replace(config, episode_schedule="random")
    env = ThromboNavEnv(batch_size=[min(num_envs, episodes)], device=device, config=training, seed=seed)
    scores, rates = [], {}
    for action in candidates:
        records, _ = run_episodes(env, ConstantPolicy(action), episodes, seed)
        success = sum(r["episode_success"] > 0.5 for r in records) / len(records)
        ratio = sum(r["episode_path_ratio"] for r in records) / len(records)
        scores.append((success, ratio))
        rates[push_name(action)] = success
    env.close()
    best = max(range(len(candidates)), key=lambda k: scores[k])
    return tuple(float(a) for a in candidates[best]), rates


def push_name(action: Sequence[float]) -> str:
    return "push[" + ",".join(f"{a:g}" for a in action) + "]"


def baseline_policy(
    name: str, env: ThromboNavEnv, seed: int, push_action: Sequence[float] | None = None
) -> TensorDictModuleBase:
    """The policy of baseline `name` (one of BASELINES) acting in `env`."""
    if name == "random":
        return RandomPolicy(ACTION_DIM, seed)
    if name == "push":
        if push_action is None:
            raise ValueError("the push baseline needs its action (choose_push picks it on training episodes)")
        return ConstantPolicy(push_action)
    if name == "scripted":
        return ScriptedController(env)
    if name == "oracle":
        return SimulatorOracle(env, OracleConfig(seed=seed))
    raise ValueError(f"baseline {name!r} is unknown; valid: {', '.join(BASELINES)}")
