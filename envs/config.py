"""Settings of the navigation environment, with the paper's defaults, validated on construction."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, replace

from envs.anatomy.patients import list_patients, patient_path
from envs.tasks import TASK_NAMES, Task, resolve_tasks, task_spec
from kernels.checks import require_valid
from kernels.rod_solver import RodSolverConfig

TIP_DEVICES = ("guidewire", "leading")
EPISODE_SCHEDULES = ("random", "balanced")


@dataclass(frozen=True)
class RewardConfig:
    """R = step + path * delta_path_length_mm + target * [reached] (the paper's Eq. 1)."""

    step: float = -0.00015
    path: float = -0.001
    target: float = 1.0


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an episode distribution. Defaults are the paper's settings.

    Actions are normalised to [-1, 1] per dimension (values outside are clipped) and map to
    `translation_limit_mm_s` and `rotation_limit_deg_s`; one action is held for 1 / control_hz s.
    """

    #: Shipped task names (A1 ... A3R) or tasks given by their vessels, mappings with `name`, `start`,
    #: `target` and optional `start_window` / `target_window` (`envs.tasks.task_from_spec`). The
    #: environment's "task_index" is the position in this list (or in `task_space`).
    tasks: tuple[str | dict, ...] = tuple(TASK_NAMES)
    #: Shipped patient ids (P01 ... P10) and paths to patient files or folders
    #: (`scripts/import_patient.py`), mixed; paths are stored resolved (absolute).
    patients: tuple[str, ...] = field(default_factory=lambda: tuple(list_patients()))
    #: The task names whose positions "task_index" reports, when they differ from `tasks`' own order:
    #: an agent trained on other tasks (evaluation) sees its own indices. None: `tasks`' order.
    task_space: tuple[str, ...] | None = None
    max_steps: int = 200
    control_hz: float = 7.5
    translation_limit_mm_s: float = 40.0
    rotation_limit_deg_s: float = 180.0
    augment: bool = True
    scale_range: tuple[float, float] = (0.7, 1.3)
    lao_rao_deg: float = 0.0
    cra_cau_deg: float = 0.0
    tip_device: str = "guidewire"
    catheter_lag_mm: float = 20.0
    #: If set, start and target are redrawn until their (unscaled) centreline path is at most this
    #: long, mm: a curriculum/test option giving short episodes; None keeps the paper's draws.
    max_start_target_path_mm: float | None = None
    #: If set, a start drawn farther than this from the target along the centreline route is moved
    #: along the route to this distance before the target, mm (the devices are pre-inserted up to
    #: it): every task, A1's 200+ mm included, becomes an episode of at most this path, and the
    #: start may then lie past the task's start vessel. A scaled-down study's option (the paper
    #: draws starts in the start vessel); exclusive with `max_start_target_path_mm`.
    start_within_path_mm: float | None = None
    #: "random" draws each episode's patient and task; "balanced" cycles through every
    #: (patient, task) pair by the episode's global index (evaluation: equal coverage, and the same
    #: episodes for any number of environments). Starts, targets and scales stay seeded draws.
    episode_schedule: str = "random"
    #: Draw each environment's next episode ahead of its reset, on the host while the device runs a
    #: step (the draw is route finding in numpy, ~1 ms an episode). The episodes are the same either
    #: way; None means on for CUDA (where the draws overlap the GPU's work) and off for the CPU.
    predraw_episodes: bool | None = None
    #: Also relax each predrawn episode's start ahead of its reset, in a second simulator batch of the
    #: same size (on CUDA on a side stream, where the relaxation overlaps the step), so that a reset
    #: copies a relaxed state in instead of running the relaxation (half a step on the GPU, however
    #: few environments reset). The states are bitwise the same either way; it doubles the rods'
    #: memory and needs the predraw. Off by default until measured on a GPU (scripts/bench_sim.py).
    presettle_episodes: bool = False
    reward: RewardConfig = field(default_factory=RewardConfig)
    rod: RodSolverConfig = field(default_factory=RodSolverConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(task_spec(task) for task in resolve_tasks(self.tasks)))
        patients = (self.patients,) if isinstance(self.patients, str) else tuple(self.patients)
        if not patients:
            raise ValueError(f"patients must name at least one patient, e.g. one of {', '.join(list_patients())}")
        resolved = tuple(str(patient_path(p) or p) for p in patients)
        repeated = sorted({p for p in resolved if resolved.count(p) > 1})
        if repeated:
            raise ValueError(f"patients {list(patients)} repeat {repeated}; name each patient once")
        object.__setattr__(self, "patients", resolved)
        object.__setattr__(self, "scale_range", tuple(float(s) for s in self.scale_range))
        if self.task_space is not None:
            space = (self.task_space,) if isinstance(self.task_space, str) else tuple(self.task_space)
            if not all(isinstance(t, str) and t for t in space) or len(set(space)) != len(space):
                raise ValueError(f"task_space {list(space)!r} is invalid; must be distinct task names, or None")
            object.__setattr__(self, "task_space", space)
            absent = [t.name for t in resolve_tasks(self.tasks) if t.name not in self.task_space]
            if absent:
                raise ValueError(
                    f"task(s) {absent} are not in task_space {list(self.task_space)}: an agent trained on "
                    f"{list(self.task_space)} has no task index for them"
                )
        checks = [
            ("max_steps", isinstance(self.max_steps, int) and self.max_steps >= 1, "an int >= 1"),
            ("control_hz", self.control_hz > 0 and math.isfinite(self.control_hz), "> 0"),
            ("translation_limit_mm_s", self.translation_limit_mm_s > 0, "> 0"),
            ("rotation_limit_deg_s", self.rotation_limit_deg_s > 0, "> 0"),
            ("catheter_lag_mm", self.catheter_lag_mm >= 0, ">= 0"),
            ("tip_device", self.tip_device in TIP_DEVICES, f"one of {TIP_DEVICES}"),
            ("episode_schedule", self.episode_schedule in EPISODE_SCHEDULES, f"one of {EPISODE_SCHEDULES}"),
            ("predraw_episodes", isinstance(self.predraw_episodes, bool | None), "None, True or False"),
            ("presettle_episodes", isinstance(self.presettle_episodes, bool), "True or False"),
        ]
        if self.presettle_episodes and self.predraw_episodes is False:
            checks.append(("presettle_episodes", False, "False while predraw_episodes = False (it relaxes predraws)"))
        for name in ("max_start_target_path_mm", "start_within_path_mm"):
            limit = getattr(self, name)
            ok = limit is None or (isinstance(limit, int | float) and math.isfinite(limit) and limit > 0)
            checks.append((name, ok, "None or a finite number of mm > 0"))
        if self.start_within_path_mm is not None and self.max_start_target_path_mm is not None:
            checks.append(("start_within_path_mm", False, "None while max_start_target_path_mm is set"))
        lo, hi = self.scale_range if len(self.scale_range) == 2 else (math.nan, math.nan)
        checks.append(("scale_range", 0.5 <= lo <= hi <= 1.5, "a (low, high) pair within [0.5, 1.5]"))
        require_valid("EnvConfig.", checks, self)

    @property
    def task_list(self) -> tuple[Task, ...]:
        """The tasks, `Task.index` being each one's "task_index" (its position in `task_names`)."""
        tasks = resolve_tasks(self.tasks)
        if self.task_space is None:
            return tasks
        return tuple(dataclasses.replace(t, index=self.task_space.index(t.name)) for t in tasks)

    @property
    def task_names(self) -> tuple[str, ...]:
        """The names indexed by "task_index": `task_space`, else the tasks' own names in order."""
        return self.task_space if self.task_space is not None else tuple(t.name for t in resolve_tasks(self.tasks))

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    def with_rod(self, **changes) -> EnvConfig:
        """A copy with these `RodSolverConfig` fields changed (validated by it)."""
        return replace(self, rod=replace(self.rod, **changes))

    @classmethod
    def from_dict(cls, values: dict) -> EnvConfig:
        """Build from plain values (e.g. a Hydra config), rejecting unknown keys by name."""
        values = dict(values)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown environment option(s) {unknown}; valid options are {sorted(known)}")
        if isinstance(values.get("reward"), dict):
            values["reward"] = RewardConfig(**values["reward"])
        if isinstance(values.get("rod"), dict):
            values["rod"] = RodSolverConfig(**values["rod"])
        return cls(**values)
