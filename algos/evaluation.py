"""Deterministic evaluation on fixed episodes: success rate, procedure time, path ratio, tip forces.

Follows the paper's protocol (Robertshaw et al. 2025, "Training and evaluation"): a fixed set of
evaluation episodes (there 250, every 2.5e5 exploration steps), the policy's mean action, and per
task the success rate, the procedure time of successful episodes and the path ratio (stEVE's
definition, see `envs/thrombonav_env.py`), plus the mean and peak guidewire-tip contact force.

Episodes are fixed by the environment's seed: `ThromboNavEnv` draws episode k of environment i
from (seed, i, k) only, so re-seeding before each evaluation gives the same episodes every time
and for every agent (and for the random-action baseline).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from envs.tasks import TASK_NAMES
from envs.thrombonav_env import EPISODE_KEYS

#: Safety limit on evaluation length, in multiples of the episodes' step budget.
MAX_STEPS_FACTOR = 4


class RandomPolicy(TensorDictModuleBase):
    """Uniform random actions in [-1, 1] from its own seeded generator (the baseline, and heat-up)."""

    in_keys: list = []
    out_keys: list = ["action"]

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        super().__init__()
        self.action_dim = int(action_dim)
        self.generator = torch.Generator().manual_seed(int(seed))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, self.action_dim)
        action = torch.rand(shape, generator=self.generator) * 2.0 - 1.0
        tensordict.set("action", action.to(tensordict.device or "cpu"))
        return tensordict


def _summary(records: list[dict[str, float]]) -> dict[str, float]:
    success = np.array([r["episode_success"] for r in records])
    time_s = np.array([r["episode_procedure_time_s"] for r in records])
    out = {
        "episodes": float(len(records)),
        "success_rate": float(success.mean()),
        "procedure_time_s": float(time_s[success > 0.5].mean()) if success.any() else math.nan,
        "path_ratio": float(np.mean([r["episode_path_ratio"] for r in records])),
        "mean_tip_force_n": float(np.mean([r["episode_mean_tip_force_n"] for r in records])),
        "peak_tip_force_n": float(np.max([r["episode_peak_tip_force_n"] for r in records])),
        "trajectory_length_mm": float(np.mean([r["episode_trajectory_length_mm"] for r in records])),
        "steps": float(np.mean([r["episode_steps"] for r in records])),
        "fault_rate": float(np.mean([r["episode_fault"] for r in records])),
    }
    return out


@torch.no_grad()
def run_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    num_episodes: int,
    seed: int,
    record_keys: Sequence | None = None,
) -> tuple[list[dict], TensorDictBase | None]:
    """The first `num_episodes` episodes of `env` seeded with `seed`: per-episode metric records,
    and, if `record_keys` is given, their transitions (flat [N], episodes contiguous, same order).

    Environment i runs its episodes 0..K-1 (K = ceil(num_episodes / E)); episodes are taken in
    (episode number, environment) order, so the set depends only on `seed`, E and `num_episodes`.
    """
    if not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes = {num_episodes!r} is invalid; must be an int >= 1")
    num_envs = int(env.batch_size[0])
    per_env = math.ceil(num_episodes / num_envs)
    env.set_seed(seed)
    finished: list[list[tuple[dict, TensorDictBase | None]]] = [[] for _ in range(num_envs)]
    running: list[list[TensorDictBase]] = [[] for _ in range(num_envs)]
    td = env.reset()
    config = getattr(getattr(env, "base_env", env), "config", None)
    step_budget = MAX_STEPS_FACTOR * per_env * (config.max_steps if config is not None else 1000)
    for _ in range(step_budget):
        td = policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        nxt = td["next"]
        if record_keys is not None:
            step = td.select(*record_keys, strict=False)
            for env_id in range(num_envs):
                if len(finished[env_id]) < per_env:
                    running[env_id].append(step[env_id].clone())
        done = nxt["done"].reshape(num_envs)
        for env_id in torch.nonzero(done).flatten().tolist():
            if len(finished[env_id]) < per_env:
                record = {key: float(nxt[key][env_id]) for key in EPISODE_KEYS}
                record["task_index"] = int(nxt["task_index"][env_id])
                record["episode_number"] = len(finished[env_id])
                record["env_id"] = env_id
                steps = torch.stack(running[env_id]) if record_keys is not None else None
                running[env_id] = []
                finished[env_id].append((record, steps))
        if all(len(f) >= per_env for f in finished):
            break
        td = td_next
    else:
        raise RuntimeError(f"evaluation did not finish {num_episodes} episodes in {step_budget} steps")
    ordered = [finished[i][k] for k in range(per_env) for i in range(num_envs)][:num_episodes]
    records = [record for record, _ in ordered]
    transitions = torch.cat([steps for _, steps in ordered]) if record_keys is not None else None
    return records, transitions


def summarise(records: list[dict]) -> dict[str, dict[str, float]]:
    """{"all": metrics, task name: metrics, ...} for the tasks present in `records`."""
    out = {"all": _summary(records)}
    for index, name in enumerate(TASK_NAMES):
        of_task = [r for r in records if r["task_index"] == index]
        if of_task:
            out[name] = _summary(of_task)
    return out


def evaluate(env: EnvBase, policy: TensorDictModuleBase, num_episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """Run `policy` (deterministic, for an agent) on the fixed episodes of `seed` and summarise per task."""
    return summarise(run_episodes(env, policy, num_episodes, seed)[0])


def flatten_metrics(summary: dict[str, dict[str, float]], prefix: str = "eval") -> dict[str, float]:
    """{"eval/all/success_rate": ..., "eval/A1/path_ratio": ...}: clear names for the logger."""
    return {f"{prefix}/{group}/{name}": value for group, metrics in summary.items() for name, value in metrics.items()}
