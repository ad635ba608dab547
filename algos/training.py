"""The training loop, for any `Agent` (SAC, TD-MPC2, ...): env, collector, replay, updates, evaluation, logs.

Reads top to bottom (CleanRL style): settings, environment, agent, replay buffer, then the loop of
collect -> store -> update -> evaluate -> checkpoint -> log. The schedule follows the paper and
stEVE (Robertshaw et al. 2025; Karstensen et al. 2024): random actions for `heatup_steps`, then
the agent's stochastic policy with `updates_per_step` gradient updates per exploration step
(stEVE: 1 per 20), deterministic evaluation on fixed episodes every `eval_every_steps` (paper:
2.5e5 steps, 250 episodes), and "best"/"latest" checkpoints.

An exploration step is one transition of one environment; with E batched environments one
collector step makes E of them. Resuming (`resume=true`) restores the step counters, the agent
and its optimisers, the replay buffer, every RNG and the environments' episode counters from
`checkpoints/latest.pt`; episodes in progress at the checkpoint end there (their stored steps
are kept, marked as a segment end) and the environments start their next episodes.
"""

from __future__ import annotations

import math
import random
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from algos.agent import Agent
from algos.checkpoint import CheckpointManager
from algos.distributed.group import init_data_parallel
from algos.evaluation import RandomPolicy, flatten_metrics
from algos.logging import QuietLogger, RunLogger
from algos.registry import checkpoint_task_names, make_agent
from algos.replay import (
    REPLAY_DEVICE_CHOICES,
    SEGMENT_END_KEY,
    TRANSITION_KEYS,
    add_trajectories,
    load_trajectory_dataset,
    make_replay_buffer,
    mark_column_ends,
    parse_replay_device,
    remap_task_index,
    replay_device_for,
    sample_sequences,
    transitions_for_replay,
)
from envs.config import EnvConfig
from envs.tasks import TASK_NAMES, resolve_tasks, task_spec
from envs.thrombonav_env import ACTION_DIM, OBS_DIM, ThromboNavEnv
from kernels.checks import is_int, is_number, require_valid


# ------------------------------------------------------------------------------------------ settings
def _is_replay_device(value) -> bool:
    try:
        parse_replay_device(value)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class TrainSettings:
    """The loop's knobs (Hydra: `training.*`, `replay.*` (REPLAY_FIELDS), and the algorithm's schedule
    keys (SCHEDULE_FIELDS)). These defaults are the configs' too (algos/config_schema.py)."""

    total_steps: int  # exploration steps (transitions over all environments); paper: 1e7
    heatup_steps: int  # random-action steps before learning
    updates_per_step: float  # gradient updates per exploration step
    batch_size: int  # sub-trajectories per update
    steps_per_collect: int = 50  # collector steps per environment between update phases
    eval_every_steps: int = 250_000  # paper: every 2.5e5 exploration steps
    eval_episodes: int = 250  # paper: 250 episodes
    eval_num_envs: int = 16
    eval_seed: int = 1_000_003  # fixed evaluation episodes
    checkpoint_every_steps: int = 250_000
    log_every_steps: int = 10_000
    replay_capacity: int = 1_000_000  # transitions; up to 1e7 (use replay.storage=memmap for large buffers)
    replay_storage: str = "memory"  # memory | memmap (LazyMemmapStorage under run_dir/replay_memmap)
    #: auto (the env's GPU when the whole capacity fits in half its free memory) | cpu | cuda[:N]
    #: (algos.replay.choose_replay_device)
    replay_device: str = "auto"
    store_recurrent_state: bool = True  # keep the LSTM state per step (R2D2 stored state + burn-in)
    #: wall-clock seconds in the loop, counted over resumptions; the run then evaluates, checkpoints and stops
    time_limit_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        at_least_one = [
            "total_steps", "batch_size", "eval_every_steps", "eval_episodes", "eval_num_envs",
            "checkpoint_every_steps", "log_every_steps",
        ]  # fmt: skip
        checks = [(name, is_int(getattr(self, name), 1), "an int >= 1") for name in at_least_one]
        checks += [
            ("heatup_steps", is_int(self.heatup_steps, 0), "an int >= 0"),
            (
                "updates_per_step",
                is_number(self.updates_per_step) and 0 < self.updates_per_step <= 64,
                "a number in (0, 64]",
            ),
            # torchrl 0.15's two-dimensional storage cannot take [E, 1] collector batches
            ("steps_per_collect", is_int(self.steps_per_collect, 2), "an int >= 2"),
            ("eval_seed", is_int(self.eval_seed, 0), "an int >= 0"),
            (
                "replay_capacity",
                is_int(self.replay_capacity, 1) and self.replay_capacity <= 10**8,
                "an int in [1, 1e8]",
            ),
            ("replay_storage", self.replay_storage in ("memory", "memmap"), "'memory' or 'memmap'"),
            ("replay_device", _is_replay_device(self.replay_device), REPLAY_DEVICE_CHOICES),
            ("store_recurrent_state", isinstance(self.store_recurrent_state, bool), "true or false"),
            ("seed", is_int(self.seed, 0), "an int >= 0"),
            (
                "time_limit_s",
                self.time_limit_s is None or (is_number(self.time_limit_s) and self.time_limit_s > 0),
                "null or a number > 0",
            ),
        ]
        require_valid("training option ", checks, self)


#: `replay.<key>` -> TrainSettings field.
REPLAY_FIELDS = {
    "capacity": "replay_capacity",
    "storage": "replay_storage",
    "device": "replay_device",
    "store_recurrent_state": "store_recurrent_state",
}
#: TrainSettings fields set per algorithm, as `algo.<field>` (configs/algo/<name>.yaml).
SCHEDULE_FIELDS = ("heatup_steps", "updates_per_step", "batch_size")


@dataclass
class Counters:
    """Everything the loop counts; saved in checkpoints so a resumed run continues the same schedule."""

    env_steps: int = 0
    updates: int = 0
    episodes: int = 0
    pending_updates: float = 0.0
    next_eval_step: int = 0
    next_checkpoint_step: int = 0
    next_log_step: int = 0
    best_eval_success_rate: float = -1.0
    best_eval_path_ratio: float = -math.inf
    #: wall-clock seconds spent in the loop, over every resumption (what `time_limit_s` limits)
    train_seconds: float = 0.0


def settings_from_config(cfg: dict[str, Any]) -> TrainSettings:
    """Collect the loop's settings from a composed config (dict form), naming unknown keys."""
    training, replay, algo = dict(cfg.get("training", {})), dict(cfg.get("replay", {})), cfg["algo"]
    replay.pop("seed_from", None)
    names = {f.name for f in fields(TrainSettings)}
    renamed = {REPLAY_FIELDS.get(k, k): v for k, v in replay.items()}
    values = {**training, **renamed}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown training/replay option(s) {unknown}; valid options are {sorted(names)}")
    for key in SCHEDULE_FIELDS:
        if key not in algo:
            raise ValueError(f"algo config {algo.get('name')!r} lacks {key!r} (the loop reads it from algo/*.yaml)")
        values[key] = algo[key]
    return TrainSettings(seed=int(cfg.get("seed", 0)), **values)


def env_config_from_config(cfg: dict[str, Any]) -> EnvConfig:
    """EnvConfig from `task` ("all", a task, or a list of tasks) and the `env` group's options."""
    options = dict(cfg["env"].get("options") or {})
    patients = cfg["env"].get("patients", "all")
    if patients != "all":
        options["patients"] = tuple([patients] if isinstance(patients, str) else patients)
    options["tasks"] = training_tasks(cfg.get("task", "all"))
    return EnvConfig.from_dict(options)


def training_tasks(task: Any) -> tuple:
    """The tasks of the `task` key: "all" (the five shipped), one task, or a list of distinct tasks.

    A task is a shipped name (A1 ... A3R) or a mapping with `name`, `start` and `target` vessels and
    optional arc windows (`envs.tasks.task_from_spec`), e.g. `task=[A1,{name: LVA, start:
    aortic_arch, target: left_vertebral}]`.
    """
    if task == "all":
        return tuple(TASK_NAMES)
    specs = list(task) if isinstance(task, list | tuple) else [task]
    try:
        return tuple(task_spec(t) for t in resolve_tasks(specs))
    except ValueError as err:
        raise ValueError(f"task = {task!r} is invalid: {err}") from err


def compose_config(overrides: list[str], config_name: str = "config") -> dict[str, Any]:
    """The Hydra config of `configs/` with `overrides`, as plain containers (for tests and tools).

    `scripts/train.py` gets the same config from `@hydra.main`; outside it, pass `run_dir=...`.
    """
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from algos.config_schema import register_schemas

    register_schemas()
    config_dir = str(Path(__file__).resolve().parents[1] / "configs")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        cfg = compose(config_name=config_name, overrides=list(overrides))
    return refuse_retired_keys(OmegaConf.to_container(cfg, resolve=True))


# ------------------------------------------------------------------------------------------ pieces
def make_env(env_config: EnvConfig, num_envs: int, device: str, seed: int, agent: Agent | None) -> TransformedEnv:
    """The batched env with `InitTracker` (episode starts) and the agent's recurrent-state primer
    (none for `agent=None`, e.g. random actions)."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"env.num_envs = {num_envs!r} is invalid; must be an int >= 1")
    base = ThromboNavEnv(batch_size=[num_envs], device=device, config=env_config, seed=seed)
    transforms = [InitTracker()]
    primer = agent.make_primer() if agent is not None else None
    if primer is not None:
        transforms.append(primer.to(base.device))  # its zeros are made on the primer's own device
    return TransformedEnv(base, Compose(*transforms))


class HeatupPolicy(TensorDictModuleBase):
    """The agent's exploring policy, whose action is replaced by a uniform random one while `heatup`.

    The agent still runs during heat-up so that its recurrent state is carried (and stored) as in
    normal collection.
    """

    def __init__(self, policy: TensorDictModuleBase, random_policy: RandomPolicy) -> None:
        super().__init__()
        self.policy = policy
        self.random_policy = random_policy
        self.heatup = True
        self.in_keys = policy.in_keys
        self.out_keys = policy.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        if self.heatup:
            tensordict = self.random_policy(tensordict)
        return tensordict


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's global (other libraries may use it) and torch's generators."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    # The legacy global NumPy state is saved too: libraries we call may draw from it.
    numpy_state = np.random.get_state()  # noqa: NPY002
    return {"torch": torch.get_rng_state(), "numpy": numpy_state, "python": random.getstate()}


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])


def episode_scalars(batch: TensorDictBase) -> dict[str, float]:
    """Training-episode metrics of a collector batch (episodes that ended in it)."""
    nxt = batch["next"]
    done = nxt["done"].reshape(-1)
    if not bool(done.any()):
        return {}
    pick = lambda key: nxt[key].reshape(-1)[done]  # noqa: E731
    success = pick("episode_success")
    out = {
        "train/episodes_finished": float(done.sum()),
        "train/episode_success_rate": float(success.mean()),
        "train/episode_path_ratio": float(pick("episode_path_ratio").mean()),
        "train/episode_steps": float(pick("episode_steps").mean()),
        "train/episode_peak_tip_force_n": float(pick("episode_peak_tip_force_n").mean()),
    }
    if bool((success > 0.5).any()):
        out["train/episode_procedure_time_s"] = float(pick("episode_procedure_time_s")[success > 0.5].mean())
    return out


# ------------------------------------------------------------------------------------------ the run
def refuse_retired_keys(cfg: dict[str, Any]) -> dict[str, Any]:
    """`cfg` unchanged, or a clear error for a key this version no longer reads."""
    if "algo_overrides" in cfg:
        raise ValueError(
            "algo_overrides is no longer read: put an experiment's per-algorithm settings in "
            "configs/experiment_algo/<experiment>/<algo>.yaml (merged into `algo` by the defaults list)"
        )
    return cfg


def train(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run (or resume) training as `cfg` says; returns the final counters and the last evaluation."""
    # --- settings
    settings = settings_from_config(refuse_retired_keys(cfg))
    env_config = env_config_from_config(cfg)
    algo_name, algo_agent_config = cfg["algo"]["name"], dict(cfg["algo"].get("agent") or {})
    num_envs, device = cfg["env"]["num_envs"], str(cfg["env"].get("device", "cpu"))
    # one rank of a data-parallel run (algos/distributed/__init__.py: what is global, what per rank), or one process
    dp = init_data_parallel(cfg.get("distributed"), device)
    device, run_dir = dp.device, Path(dp.broadcast_object(cfg["run_dir"]))  # rank 0's dir on every rank
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_everything(settings.seed)

    # --- agent and environments
    agent = make_agent(
        algo_name,
        algo_agent_config,
        obs_dim=OBS_DIM,
        action_dim=ACTION_DIM,
        num_tasks=len(env_config.task_names),
        device=device,
    )
    if dp.rank > 0:  # the same agent on every rank; what a rank samples is its own
        seed_everything(dp.seed(settings.seed))
    env = make_env(env_config, num_envs, device, dp.seed(settings.seed), agent)
    eval_env = make_env(env_config, settings.eval_num_envs, device, dp.seed(settings.eval_seed), agent)

    # --- replay buffer
    replay_keys = tuple(agent.recurrent_keys) if settings.store_recurrent_state else ()
    capacity = dp.split("replay.capacity", settings.replay_capacity, exact=False)  # this rank's shard
    replay_device, replay_note = replay_device_for(
        settings.replay_device, settings.replay_storage, env, capacity, replay_keys
    )
    if dp.is_main:
        print(replay_note, file=sys.stderr)
    buffer = make_replay_buffer(
        capacity,
        num_envs,
        agent.sequence_length,
        dp.split("algo.batch_size", settings.batch_size),  # this rank's part of each batch
        storage=settings.replay_storage,
        scratch_dir=run_dir / "replay_memmap",
        device=replay_device,
    )
    checkpoints = CheckpointManager(run_dir / "checkpoints")
    counters = Counters(next_eval_step=settings.eval_every_steps)
    random_policy = RandomPolicy(ACTION_DIM, seed=dp.seed(settings.seed) + 1)
    resumed_from, seeded_transitions = None, 0
    if cfg.get("resume", False) and checkpoints.has_latest():
        saved = dp.load_latest(checkpoints, buffer, num_envs, settings.seed)  # this rank's shard and state
        restore(saved, agent, env, random_policy, counters, algo_name, num_envs, env_config)
        mark_column_ends(buffer)
        resumed_from = counters.env_steps
    else:
        if cfg.get("resume", False):
            print(
                f"resume=true but {checkpoints.latest_path} does not exist: starting a new run",
                file=sys.stderr,
            )
        for path in (cfg.get("replay", {}) or {}).get("seed_from", []) or []:
            seeded_transitions += seed_buffer_from(
                buffer, path, num_envs, replay_keys, (dp.rank, dp.world_size), env_config.task_names
            )

    logger_cfg = dict(cfg.get("logger", {}) or {})
    logger = (
        RunLogger(
            run_dir,
            settings.total_steps,
            tensorboard=bool(logger_cfg.get("tensorboard", True)),
            console=bool(logger_cfg.get("console", True)),
            resume_step=resumed_from,
        )
        if dp.is_main
        else QuietLogger()
    )
    dp.wrap(agent)  # DDP all-reduces the update's gradients (nothing for one process)
    logger.log({"run/replay_on_gpu": float(replay_device.type == "cuda")}, counters.env_steps)
    if seeded_transitions:
        logger.log({"run/seeded_transitions": seeded_transitions}, counters.env_steps)
    if resumed_from is not None:
        logger.log({"run/resumed_from_env_steps": resumed_from, "run/replay_transitions": len(buffer)}, resumed_from)

    def payload() -> dict[str, Any]:
        return {
            "algo": algo_name,
            "algo_config": algo_agent_config,
            "env_config": asdict(env_config),
            "settings": asdict(settings),
            "num_envs": num_envs,
            "counters": asdict(counters),
            "agent": agent.state_dict(),
            "agent_optimizer": agent.optimizer_state(),
            "rng": rng_state(),
            "random_policy_rng": random_policy.generator.get_state(),
            "env_episode_count": env.base_env.episode_count.copy(),
        }

    # --- the loop
    explore = HeatupPolicy(agent.policy(explore=True), random_policy)
    explore.heatup = counters.env_steps < settings.heatup_steps
    eval_policy = agent.policy(explore=False)
    collector = Collector(env, explore, frames_per_batch=num_envs * settings.steps_per_collect, total_frames=-1)
    last_eval: dict[str, dict[str, float]] = {}
    update_scalars: list[dict[str, float]] = []
    tick_time, tick_steps, tick_updates = time.monotonic(), counters.env_steps, counters.updates
    start_time = tick_time - counters.train_seconds  # a resumed run's clock goes on from its checkpoint
    try:
        for batch in collector:
            # collect -> store
            # (the flag set here applies to the next batch, which starts at the updated counter)
            new_steps = batch.numel() * dp.world_size  # every rank collects as many
            explore.heatup = counters.env_steps + new_steps < settings.heatup_steps
            buffer.extend(transitions_for_replay(batch, replay_keys).to(replay_device))
            counters.env_steps += new_steps
            ended = dp.finished_episodes(batch)  # over all ranks
            counters.episodes += int(ended["next", "done"].sum())
            train_scalars = episode_scalars(ended)

            # update: `updates_per_step` per exploration step made after the heat-up
            learning_steps = counters.env_steps - max(counters.env_steps - new_steps, settings.heatup_steps)
            if learning_steps > 0:
                counters.pending_updates += learning_steps * settings.updates_per_step
                while counters.pending_updates >= 1.0:
                    update_scalars.append(agent.update(sample_sequences(buffer, agent.sequence_length)))
                    counters.updates += 1
                    counters.pending_updates -= 1.0

            # evaluate (deterministic, fixed episodes) and keep the best
            counters.train_seconds = time.monotonic() - start_time
            out_of_time = settings.time_limit_s is not None and counters.train_seconds >= settings.time_limit_s
            out_of_time = dp.broadcast_object(out_of_time)  # all ranks stop at the same batch (rank 0's clock)
            last_batch = counters.env_steps >= settings.total_steps or out_of_time
            if counters.env_steps >= counters.next_eval_step or last_batch:
                last_eval = dp.evaluate(eval_env, eval_policy, settings.eval_episodes, settings.eval_seed)
                logger.log(flatten_metrics(last_eval), counters.env_steps)
                counters.next_eval_step = counters.env_steps + settings.eval_every_steps
                overall = last_eval["all"]
                key = (overall["success_rate"], overall["path_ratio"])
                if key > (counters.best_eval_success_rate, counters.best_eval_path_ratio):
                    counters.best_eval_success_rate, counters.best_eval_path_ratio = key
                    dp.save_best(checkpoints, {**payload(), "eval": last_eval})  # written by rank 0

            # log
            if train_scalars or counters.env_steps >= counters.next_log_step:
                now = time.monotonic()
                elapsed = max(now - tick_time, 1e-9)
                steps_per_s = (counters.env_steps - tick_steps) / elapsed
                updates_per_s = (counters.updates - tick_updates) / elapsed
                scalars = dict(train_scalars)
                if counters.env_steps >= counters.next_log_step:
                    scalars.update(
                        {
                            "speed/env_steps_per_s": steps_per_s,
                            "speed/updates_per_s": updates_per_s,
                            "train/updates": counters.updates,
                            "train/episodes": counters.episodes,
                            "train/heatup": float(explore.heatup),
                        }
                    )
                    if update_scalars:  # one host sync per log: agents return their scalars as device tensors
                        names = list(update_scalars[0])
                        rows = [torch.stack([torch.as_tensor(u[n]).float() for n in names]) for u in update_scalars]
                        means = torch.stack(rows).mean(0).tolist()
                        scalars.update(zip((f"update/{n}" for n in names), means, strict=True))
                    update_scalars.clear()
                    counters.next_log_step = counters.env_steps + settings.log_every_steps
                    tick_time, tick_steps, tick_updates = now, counters.env_steps, counters.updates
                logger.log(scalars, counters.env_steps)
                logger.progress(counters.env_steps, counters.updates, steps_per_s, updates_per_s)

            # checkpoint
            finished = last_batch
            if counters.env_steps >= counters.next_checkpoint_step or finished:
                counters.next_checkpoint_step = counters.env_steps + settings.checkpoint_every_steps
                dp.save_latest(checkpoints, payload(), buffer, counters.env_steps)  # written by rank 0
            if finished:
                break
    finally:
        collector.shutdown()
        logger.close()
        dp.close()
    return {
        "counters": asdict(counters),
        "eval": last_eval,
        "run_dir": str(run_dir),
        "resumed_from": resumed_from,
        "replay_transitions": len(buffer),
        "replay_device": str(replay_device),
    }


def restore(
    payload: dict[str, Any],
    agent: Agent,
    env: TransformedEnv,
    random_policy: RandomPolicy,
    counters: Counters,
    algo_name: str,
    num_envs: int,
    env_config: EnvConfig,
) -> None:
    """Put a `latest.pt` payload back into the run's objects (the buffer is loaded by the manager)."""
    if payload["algo"] != algo_name:
        raise ValueError(f"checkpoint was written by algo {payload['algo']!r}; this run is {algo_name!r}")
    check_same_tasks_and_patients(payload, env_config)
    if payload["num_envs"] != num_envs:
        raise ValueError(
            f"checkpoint has env.num_envs = {payload['num_envs']}; this run has {num_envs} "
            "(the replay layout needs the same number)"
        )
    agent.load_state_dict(payload["agent"])
    agent.load_optimizer_state(payload["agent_optimizer"])
    for name, value in payload["counters"].items():
        setattr(counters, name, value)
    set_rng_state(payload["rng"])
    random_policy.generator.set_state(payload["random_policy_rng"])
    env.base_env.episode_count[:] = payload["env_episode_count"]


def check_same_tasks_and_patients(payload: dict[str, Any], env_config: EnvConfig) -> None:
    """Refuse, by name, a checkpoint made for other tasks or patients than `env_config`'s."""
    saved_tasks, run_tasks = list(checkpoint_task_names(payload)), list(env_config.task_names)
    if saved_tasks != run_tasks:
        legacy = "task_space" not in (payload.get("env_config") or {})
        why = " (it predates per-run task indices: its agent indexes all five shipped tasks)" if legacy else ""
        raise ValueError(f"checkpoint was trained on tasks {saved_tasks}{why}; this run has tasks {run_tasks}")
    saved_patients = list((payload.get("env_config") or {}).get("patients", []))
    if saved_patients != list(env_config.patients):
        raise ValueError(
            f"checkpoint was trained on patients {saved_patients}; this run has patients {list(env_config.patients)}"
        )


def seed_buffer_from(
    buffer,
    path: str | Path,
    num_envs: int,
    extra_keys: tuple = (),
    part: tuple[int, int] = (0, 1),
    task_names: tuple[str, ...] = tuple(TASK_NAMES),
) -> int:
    """Add a trajectory dataset (scripts/collect.py) to the replay buffer before training.

    Only the replay keys (`TRANSITION_KEYS` + `extra_keys`) are taken, so the stored layout matches
    what collection adds afterwards. `part` = (rank, world size): a data-parallel rank takes its
    contiguous part of the dataset only. Its "task_index" values are moved to this run's
    `task_names` by name (a single-task dataset's index 0 becomes that task's index here).
    """
    data, meta = load_trajectory_dataset(path, expected_obs_dim=OBS_DIM, expected_action_dim=ACTION_DIM)
    data = remap_task_index(data, meta, task_names, path)
    rank, world_size = part
    data = data[len(data) * rank // world_size : len(data) * (rank + 1) // world_size]
    keys = [k for k in TRANSITION_KEYS if k != SEGMENT_END_KEY] + list(extra_keys)
    missing = [str(k) for k in keys if k not in data.keys(True, True)]
    if missing:
        raise ValueError(f"dataset {path} lacks replay key(s) {missing}")
    selected = data.select(*keys, *([SEGMENT_END_KEY] if SEGMENT_END_KEY in data.keys() else []))
    return add_trajectories(buffer, selected, num_columns=num_envs)
