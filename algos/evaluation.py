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

from envs.outcomes import OUTCOMES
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
        device = tensordict.device
        if device is None and "observation" in tensordict.keys():
            device = tensordict.get("observation").device  # a TD without a device: follow the data
        tensordict.set("action", action.to(device or "cpu"))
        return tensordict


def mean_sd(values) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1; NaN below two values, both NaN for none)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return math.nan, math.nan
    return float(values.mean()), float(values.std(ddof=1)) if values.size > 1 else math.nan


def _summary(records: list[dict[str, float]]) -> dict[str, float]:
    column = lambda key: np.array([r[key] for r in records], dtype=np.float64)  # noqa: E731
    success = column("episode_success") > 0.5
    out = {"episodes": float(len(records)), "successful_episodes": float(success.sum())}
    for name, values in (
        ("success_rate", success.astype(np.float64)),
        ("procedure_time_s", column("episode_procedure_time_s")[success]),  # successful episodes only
        ("path_ratio", column("episode_path_ratio")),
        ("mean_tip_force_n", column("episode_mean_tip_force_n")),
        ("peak_tip_force_n_mean", column("episode_peak_tip_force_n")),
    ):
        out[name], out[f"{name}_sd"] = mean_sd(values)
    out["peak_tip_force_n"] = float(column("episode_peak_tip_force_n").max())
    out["trajectory_length_mm"] = float(column("episode_trajectory_length_mm").mean())
    out["steps"] = float(column("episode_steps").mean())
    out["fault_rate"] = float(column("episode_fault").mean())
    # How the failures ended (envs.outcomes); records written before the classes existed have none.
    outcome = column("episode_outcome") if all("episode_outcome" in r for r in records) else None
    for code, name in enumerate(OUTCOMES):
        if name not in ("success", "fault"):
            out[f"{name}_rate"] = float((outcome == code).mean()) if outcome is not None else math.nan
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
    and, if `record_keys` is given, their transitions (flat [N] on the CPU, episodes contiguous, same order).

    Environment i runs its episodes 0..K-1 (K = ceil(num_episodes / E)); episodes are taken in
    (episode number, environment) order, so the set depends only on `seed`, E and `num_episodes`
    (only on `seed` and `num_episodes` under the env's balanced schedule). A record holds the
    episode metrics (`EPISODE_KEYS`), where it ran ("episode_index" k * E + i, "env_id",
    "episode_number"), its task and patient, and how it started ("initial_path_length_mm",
    "start_tip_{x,y,z}_mm"), by which two agents' episodes can be checked to be the same.

    Torch's global generators are seeded with `seed` for the run and restored afterwards, so a
    policy that draws from them (TD-MPC2's planner samples its candidate actions) acts the same
    on every evaluation, and evaluating does not change the caller's random stream.
    """
    if not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes = {num_episodes!r} is invalid; must be an int >= 1")
    device = getattr(env, "device", None)
    cuda = [device] if device is not None and torch.device(device).type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):
        torch.manual_seed(seed)
        return _run_episodes(env, policy, num_episodes, seed, record_keys)


def _run_episodes(env, policy, num_episodes, seed, record_keys):
    num_envs = int(env.batch_size[0])
    per_env = math.ceil(num_episodes / num_envs)
    env.set_seed(seed)
    finished: list[list[tuple[dict, TensorDictBase | None]]] = [[] for _ in range(num_envs)]
    running: list[list[TensorDictBase]] = [[] for _ in range(num_envs)]
    td = env.reset()
    base = getattr(env, "base_env", env)
    config = getattr(base, "config", None)
    patient_names = list(base.patient_labels) if config is not None else None
    task_names = list(base.task_names) if config is not None else None
    start_path_mm, start_tip_mm = np.zeros(num_envs), np.zeros((num_envs, 3))

    def note_starts(observation: TensorDictBase, env_ids: list[int]) -> None:
        start_path_mm[env_ids] = observation["path_length_mm"][env_ids, 0].double().cpu().numpy()
        start_tip_mm[env_ids] = observation["tip_position_mm"][env_ids].double().cpu().numpy()

    note_starts(td, list(range(num_envs)))
    step_budget = MAX_STEPS_FACTOR * per_env * (config.max_steps if config is not None else 1000)
    for _ in range(step_budget):
        td = policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        nxt = td["next"]
        if record_keys is not None:
            step = td.select(*record_keys, strict=False).to("cpu")  # one transfer per step, not per env
            for env_id in range(num_envs):
                if len(finished[env_id]) < per_env:
                    running[env_id].append(step[env_id].clone())
        done_ids = torch.nonzero(nxt["done"].reshape(num_envs)).flatten().tolist()
        for env_id in done_ids:
            if len(finished[env_id]) < per_env:
                record = {key: float(nxt[key][env_id]) for key in EPISODE_KEYS}
                task_index, patient_index = int(nxt["task_index"][env_id]), int(nxt["patient_index"][env_id])
                record.update(
                    episode_index=len(finished[env_id]) * num_envs + env_id,
                    env_id=env_id,
                    episode_number=len(finished[env_id]),
                    task_index=task_index,
                    task=task_names[task_index] if task_names else str(task_index),
                    patient=patient_names[patient_index] if patient_names else str(patient_index),
                    initial_path_length_mm=float(start_path_mm[env_id]),
                    **{f"start_tip_{axis}_mm": float(start_tip_mm[env_id, i]) for i, axis in enumerate("xyz")},
                )
                steps = torch.stack(running[env_id]) if record_keys is not None else None
                running[env_id] = []
                finished[env_id].append((record, steps))
        if all(len(f) >= per_env for f in finished):
            break
        if done_ids:
            note_starts(td_next, done_ids)
        td = td_next
    else:
        raise RuntimeError(f"evaluation did not finish {num_episodes} episodes in {step_budget} steps")
    ordered = [finished[i][k] for k in range(per_env) for i in range(num_envs)][:num_episodes]
    records = [record for record, _ in ordered]
    transitions = torch.cat([steps for _, steps in ordered]) if record_keys is not None else None
    return records, transitions


#: How episodes can be grouped (`group_records`, `summarise`): by task or by patient.
GROUPINGS = ("task", "patient")


def task_order(names) -> list[str]:
    """Task names in report order: the shipped tasks in TASK_NAMES order, then others as they come."""
    names = list(dict.fromkeys(names))
    return [t for t in TASK_NAMES if t in names] + [t for t in names if t not in TASK_NAMES]


def group_records(records: list[dict], by: str = "task") -> dict[str, list[dict]]:
    """{"all": every record, group: its records, ...}: the shipped tasks in TASK_NAMES order, then
    other tasks in order of appearance; patients sorted."""
    if by not in GROUPINGS:
        raise ValueError(f"by = {by!r} is invalid; must be one of {GROUPINGS}")
    seen = [r[by] for r in records]
    names = task_order(seen) if by == "task" else sorted(set(seen))
    groups = {"all": list(records), **{name: [] for name in names}}
    for record in records:
        groups[record[by]].append(record)
    return groups


def summarise(records: list[dict], by: str = "task") -> dict[str, dict[str, float]]:
    """{"all": metrics, group: metrics, ...} per task or per patient (`group_records`).

    Each metric is the mean over the group's episodes (procedure time over its successful ones),
    with its sample standard deviation under "<name>_sd"; "peak_tip_force_n" is the largest peak.
    """
    if not records:
        raise ValueError("summarise needs at least one episode record")
    return {name: _summary(group) for name, group in group_records(records, by).items()}


def evaluate(env: EnvBase, policy: TensorDictModuleBase, num_episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """Run `policy` (deterministic, for an agent) on the fixed episodes of `seed` and summarise per task."""
    return summarise(run_episodes(env, policy, num_episodes, seed)[0])


def flatten_metrics(summary: dict[str, dict[str, float]], prefix: str = "eval") -> dict[str, float]:
    """{"eval/all/success_rate": ..., "eval/A1/path_ratio": ...}: clear names for the logger."""
    return {f"{prefix}/{group}/{name}": value for group, metrics in summary.items() for name, value in metrics.items()}
