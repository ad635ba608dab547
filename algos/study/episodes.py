"""Run several agents on the same fixed evaluation episodes (the paper's evaluation protocol).

Robertshaw et al. 2025 ("Training and evaluation"): 250 evaluation episodes over the ten patients
and five tasks, the policy's mean action, success rate, procedure time and path ratio. Here the
episodes come from the environment's balanced schedule (`EnvConfig.episode_schedule`): every
(patient, task) pair in turn, starts and targets drawn from the evaluation seed, no scale
augmentation, so every agent, and the uniform-random baseline ("random"), faces identical
episodes whatever its batch size. Besides checkpoints, an agent may be a baseline that learns
nothing (`algos.baselines`): "random", "push" (the best constant push, chosen on training
episodes), and the privileged "scripted" and "oracle" controllers (the ceiling). A held-out list
names patients kept out of training (the generalisation test: train on 8, evaluate on 2); agents
that trained on one of them are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from algos.baselines import BASELINES, baseline_policy, choose_push, push_name
from algos.checkpoint import load_checkpoint
from algos.evaluation import run_episodes
from algos.registry import agent_from_checkpoint, checkpoint_task_names
from algos.training import make_env
from envs.anatomy.patients import list_patients, patient_path
from envs.config import EnvConfig
from envs.tasks import TASK_NAMES

#: Options the evaluation sets itself: fixed episodes, no augmentation.
EVALUATION_OPTIONS = {"episode_schedule": "balanced", "augment": False}


@dataclass(frozen=True)
class AgentSource:
    """An agent to evaluate: a scripts/train.py checkpoint, or a baseline (one of `BASELINES`)."""

    name: str
    checkpoint: Path | None = None
    payload: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    baseline: str | None = None

    @property
    def is_baseline(self) -> bool:
        return self.checkpoint is None

    def env_config(self, env_config: EnvConfig) -> EnvConfig:
        """`env_config` as this agent must see it: "task_index" in its own task indices (matched by
        name; a task it was not trained on is refused by name). Baselines take it as it is."""
        if self.is_baseline:
            return env_config
        return replace(env_config, task_space=checkpoint_task_names(self.payload))

    def describe(self) -> dict[str, Any]:
        if self.is_baseline:
            return {"name": self.name, "checkpoint": None, "algo": self.baseline}
        env = self.payload.get("env_config", {})
        return {
            "name": self.name,
            "checkpoint": str(self.checkpoint),
            "algo": self.payload["algo"],
            "trained_env_steps": self.payload.get("counters", {}).get("env_steps"),
            "trained_tasks": list(env.get("tasks", [])),
            "trained_patients": list(env.get("patients", [])),
        }


def load_agent_sources(agents: Sequence[str], names: Sequence[str] | None = None) -> list[AgentSource]:
    """Checkpoint paths or baseline names (`BASELINES`), named by `names` or else by algorithm or
    baseline (made unique with _2, _3...)."""
    if not agents:
        raise ValueError(
            f"agents is empty; give one or more checkpoints (best.pt / latest.pt) or baselines ({', '.join(BASELINES)})"
        )
    if names is not None and len(names) != len(agents):
        raise ValueError(f"names has {len(names)} entries for {len(agents)} agents; give one name per agent")
    if names is not None and len(set(map(str, names))) != len(names):
        raise ValueError(f"names {list(names)} repeat a name; agent names must be unique")
    sources = []
    for number, agent in enumerate(agents):
        agent = str(agent)
        baseline = agent if agent in BASELINES else None
        payload = {} if baseline else load_checkpoint(agent)
        name = str(names[number]) if names is not None else (baseline or payload["algo"])
        sources.append(AgentSource(name, None if baseline else Path(agent), payload, baseline))
    taken: dict[str, int] = {}
    unique = []
    for source in sources:
        taken[source.name] = taken.get(source.name, 0) + 1
        name = source.name if taken[source.name] == 1 else f"{source.name}_{taken[source.name]}"
        unique.append(replace(source, name=name))
    return unique


def _choose(value, trained: Sequence, every: Sequence[str], what: str) -> tuple:
    """'trained', 'all' (the shipped ones) or the given list; `EnvConfig` checks each entry by name."""
    if value in (None, "trained"):
        return tuple(trained)
    if value == "all":
        return tuple(every)
    chosen = (value,) if isinstance(value, str | dict) else tuple(value)
    if not chosen:
        raise ValueError(f"{what} = {value!r} is invalid; must be 'trained', 'all' or a non-empty list")
    return chosen


def evaluation_env_config(
    sources: Sequence[AgentSource],
    tasks: str | Sequence[str] = "trained",
    patients: str | Sequence[str] = "trained",
    held_out: Sequence[str] = (),
    options: dict[str, Any] | None = None,
) -> EnvConfig:
    """The evaluation environment: the first checkpoint's env settings (defaults for random only),
    with the chosen tasks and patients ("trained": the first checkpoint's), the held-out patients
    if given, `options` (EnvConfig fields), and the fixed-episode settings."""
    first = next((s for s in sources if not s.is_baseline), None)
    base = dict(first.payload["env_config"]) if first is not None else asdict(EnvConfig())
    base.pop("task_space", None)  # each agent's own task indices are set per agent (`AgentSource.env_config`)
    options = dict(options or {})
    forced = sorted(set(options) & set(EVALUATION_OPTIONS))
    if forced:
        raise ValueError(f"env option(s) {forced} are fixed by the evaluation ({EVALUATION_OPTIONS}); remove them")
    held_out = tuple(held_out or ())
    if held_out:
        if patients not in (None, "trained"):
            raise ValueError(f"give either patients ({patients!r}) or held_out ({list(held_out)}), not both")
        patients = held_out
        resolved = {str(patient_path(p) or p) for p in held_out}
        for source in sources:
            seen = sorted(resolved & set(source.describe().get("trained_patients", [])))
            if seen:
                raise ValueError(f"agent {source.name!r} trained on held-out patient(s) {seen}")
    base["tasks"] = _choose(tasks, base["tasks"], TASK_NAMES, "tasks")
    base["patients"] = _choose(patients, base["patients"], list_patients(), "patients")
    return EnvConfig.from_dict({**base, **options, **EVALUATION_OPTIONS})


def evaluate_agents(
    sources: Sequence[AgentSource],
    env_config: EnvConfig,
    episodes: int,
    num_envs: int = 16,
    device: str = "cpu",
    seed: int = 1_000_003,
    notes: dict[str, Any] | None = None,
) -> dict[str, list[dict]]:
    """{agent name: per-episode records} of every agent on the same `episodes` fixed episodes.

    The push baseline is chosen first, on training episodes of the same tasks and patients
    (`algos.baselines.choose_push`: the random schedule, the first checkpoint's augmentation, a
    seed of its own); `notes`, if given, receives its action and every candidate's success.
    """
    if env_config.episode_schedule != "balanced":
        raise ValueError("evaluate_agents needs the balanced schedule (use evaluation_env_config)")
    push_action = None
    if any(s.baseline == "push" for s in sources):
        first = next((s for s in sources if not s.is_baseline), None)
        augment = bool(first.payload["env_config"].get("augment", True)) if first is not None else True
        training = replace(env_config, augment=augment)
        push_action, candidates = choose_push(training, min(episodes, 50), min(num_envs, 50), device)
        if notes is not None:
            notes["push"] = {"action": list(push_action), "name": push_name(push_action), "candidates": candidates}
    out = {}
    for source in sources:
        agent = None if source.is_baseline else agent_from_checkpoint(source.payload, device)
        env = make_env(source.env_config(env_config), num_envs, device, seed, agent)
        if agent is None:
            policy = baseline_policy(source.baseline, env.base_env, seed, push_action)
        else:
            policy = agent.policy(explore=False)
        records, _ = run_episodes(env, policy, episodes, seed)
        env.close()
        out[source.name] = records
    return out
