"""The five navigation tasks of the paper's first phase of mechanical thrombectomy.

Robertshaw et al. (MICCAI 2025, Fig. 1, after the MT phases of Crossley et al. 2019) split the
femoral-to-ICA navigation into A1 (common iliac -> top of the descending aorta), A2L / A2R (top
of the descending aorta -> left / right common carotid; the right one through the
brachiocephalic trunk) and A3L / A3R (common carotid -> internal carotid). "A target was
randomly sampled from the set of points within the target vessel, and guide catheter and
guidewire navigated to it from a randomly sampled point in the starting vessel."

Choices made here, fixed for every patient:

- "Top of the descending aorta" is the last 20% of the descending thoracic aorta's centerline,
  i.e. the arc-length fraction window (0.8, 1.0) toward the isthmus (28-46 mm in the shipped
  patients). It is A1's target and A2's start, so A1 ends where A2 begins.
- "A point within a vessel" is a point of its centerline that the pathfinder places in that
  vessel (`Pathfinder.owned_arc_intervals`): the first millimetres of a branch that still lie
  inside its parent's lumen belong to the parent, so an A2L target is never a point on the arch
  axis at the LCCA ostium. Samples are uniform in arc length over that set, within the window.
- The target is reached when the tip is within the target's cross-section: the distance from
  the tip to the target point is at most the lumen radius at the target point (the paper:
  "within a threshold equal to the entire cross-section of the vessel"; stEVE used 5 mm).
- Devices start pre-inserted along the centerline route from the femoral access (first point
  of the root vessel) to the start point.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from envs.anatomy.derived import vasculature_digest
from envs.anatomy.pathfinder import Pathfinder
from envs.anatomy.vasculature import VESSEL_NAMES, Vasculature, VasculatureError

#: Arc-length fraction window of the descending thoracic aorta called its "top" (toward the isthmus).
TOP_OF_DESCENDING_AORTA: tuple[float, float] = (0.8, 1.0)
#: The sampling set of a start or target must be at least this long, or the task cannot use the vessel.
MIN_SAMPLING_LENGTH_MM = 1.0


@dataclass(frozen=True)
class VesselSample:
    """A sampled start or target: a centerline point, where it is, and the route to it from the access.

    The route is found on first use (an environment needs it for starts only; route finding is
    most of the cost of drawing an episode).
    """

    vessel: str
    arc_mm: float
    point_mm: np.ndarray
    radius_mm: float
    finder: Pathfinder = field(repr=False, compare=False)

    @functools.cached_property
    def route_mm(self) -> np.ndarray:
        """(M, 3) centerline polyline from the femoral access to `point_mm`, mm."""
        return self.finder.route_from_access(self.vessel, self.arc_mm)

    @property
    def route_length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.route_mm, axis=0), axis=1).sum())


def _check_window(window, what: str) -> tuple[float, float]:
    try:
        lo, hi = (float(w) for w in window)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} must be a (low, high) pair of arc fractions, got {window!r}") from err
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"{what} {window!r} must satisfy 0 <= low < high <= 1 (fractions of arc length)")
    return lo, hi


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, int | np.integer):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator or an int seed, got {type(rng).__name__}")


def _finder(vasculature: Vasculature, pathfinder: Pathfinder | None) -> Pathfinder:
    if pathfinder is None:
        return Pathfinder.for_vasculature(vasculature)
    if pathfinder.vasculature is not vasculature and vasculature_digest(pathfinder.vasculature) != vasculature_digest(
        vasculature
    ):
        raise ValueError(
            f"the pathfinder was built for vasculature {pathfinder.vasculature.name!r}, "
            f"not for {vasculature.name!r}"
        )
    return pathfinder


@dataclass(frozen=True)
class Task:
    """A navigation task: from a (windowed) start vessel to a (windowed) target vessel.

    Windows are (low, high) fractions of the vessel's centerline arc length, from its first
    point (the end nearer the femoral access).
    """

    name: str
    index: int
    start_vessel: str
    target_vessel: str
    start_window: tuple[float, float] = (0.0, 1.0)
    target_window: tuple[float, float] = (0.0, 1.0)
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"task name must be a non-empty string, got {self.name!r}")
        for role, vessel in (("start_vessel", self.start_vessel), ("target_vessel", self.target_vessel)):
            # Any vessel of a loaded patient may be named (imported patients carry extra vessels);
            # whether the patient has it is checked when the task is bound to it (`check`).
            if not isinstance(vessel, str) or not vessel.strip():
                raise ValueError(
                    f"task {self.name!r}: {role} {vessel!r} is not a vessel name; give a vessel of the "
                    f"patients, e.g. one of {', '.join(VESSEL_NAMES)}"
                )
        if self.start_vessel == self.target_vessel:
            raise ValueError(f"task {self.name!r}: start and target vessel are both {self.start_vessel!r}")
        object.__setattr__(
            self, "start_window", _check_window(self.start_window, f"task {self.name!r} start_window")
        )
        object.__setattr__(
            self, "target_window", _check_window(self.target_window, f"task {self.name!r} target_window")
        )

    # ----------------------------------------------------------------- binding
    def check(self, vasculature: Vasculature, pathfinder: Pathfinder | None = None) -> None:
        """Raise `VasculatureError` unless `vasculature` can serve this task.

        Needs: both vessels present; a forward route from the femoral access through the start
        vessel to the target vessel (the target descends from the start in the vessel tree, so the
        devices never have to back out of a branch); and at least MIN_SAMPLING_LENGTH_MM of each
        windowed vessel that the pathfinder places in that vessel. Call it when binding a task to
        a patient, not per episode.
        """
        source = vasculature.source
        missing = [v for v in (self.start_vessel, self.target_vessel) if v not in vasculature.vessels]
        if missing:
            raise VasculatureError(
                f"{source}: task {self.name} needs {' and '.join(map(repr, missing))}, which "
                f"vasculature {vasculature.name!r} lacks (it has {', '.join(vasculature.vessel_names)})"
            )
        route = vasculature.ancestry(self.target_vessel)[::-1]
        if self.start_vessel not in route:
            raise VasculatureError(
                f"{source}: task {self.name} needs a forward route from the access through "
                f"{self.start_vessel!r} to {self.target_vessel!r}, but the route from the access is "
                f"{' -> '.join(route)}"
            )
        finder = _finder(vasculature, pathfinder)
        for role in ("start", "target"):
            intervals = self.sampling_intervals(vasculature, role, finder)
            total = float((intervals[:, 1] - intervals[:, 0]).sum()) if len(intervals) else 0.0
            if total < MIN_SAMPLING_LENGTH_MM:
                vessel, window = self._role(role)
                raise VasculatureError(
                    f"{source}: task {self.name}: only {total:.2f} mm of {vessel!r} in window {window} "
                    f"lies in that vessel's own lumen (at least {MIN_SAMPLING_LENGTH_MM} mm needed "
                    f"to sample a {role})"
                )

    def _role(self, role: str) -> tuple[str, tuple[float, float]]:
        if role == "start":
            return self.start_vessel, self.start_window
        if role == "target":
            return self.target_vessel, self.target_window
        raise ValueError(f"role must be 'start' or 'target', got {role!r}")

    # ----------------------------------------------------------------- sampling
    def sampling_intervals(
        self, vasculature: Vasculature, role: str, pathfinder: Pathfinder | None = None
    ) -> np.ndarray:
        """Arc intervals (K, 2) mm from which the start or target (`role`) is drawn uniformly."""
        vessel, (lo, hi) = self._role(role)
        finder = _finder(vasculature, pathfinder)
        length = float(finder.length_mm[finder.index_of(vessel)])
        owned = finder.owned_arc_intervals(vessel)
        clipped = np.stack(
            [np.maximum(owned[:, 0], lo * length), np.minimum(owned[:, 1], hi * length)], axis=1
        )
        return clipped[clipped[:, 1] > clipped[:, 0]]

    def sample_arcs(
        self, vasculature: Vasculature, role: str, rng, size: int, pathfinder: Pathfinder | None = None
    ) -> np.ndarray:
        """`size` arc positions (mm) on the start or target vessel, uniform over its sampling set."""
        finder = _finder(vasculature, pathfinder)
        vessel, _ = self._role(role)
        if vessel not in vasculature.vessels:
            self.check(vasculature, finder)  # raises, naming what is missing
        intervals = self.sampling_intervals(vasculature, role, finder)
        if len(intervals) == 0:
            self.check(vasculature, finder)  # raises, naming the empty window
            raise VasculatureError(f"{vasculature.source}: task {self.name}: nothing to sample a {role} from")
        lengths = intervals[:, 1] - intervals[:, 0]
        cumulative = np.cumsum(lengths)
        u = _as_rng(rng).uniform(0.0, float(cumulative[-1]), size)
        k = np.minimum(np.searchsorted(cumulative, u, side="right"), len(lengths) - 1)
        return np.minimum(intervals[k, 0] + (u - (cumulative[k] - lengths[k])), intervals[k, 1])

    def _sample(
        self, vasculature: Vasculature, role: str, rng, pathfinder: Pathfinder | None
    ) -> VesselSample:
        finder = _finder(vasculature, pathfinder)
        vessel, _ = self._role(role)
        arc = float(self.sample_arcs(vasculature, role, rng, 1, finder)[0])
        points, radii = finder.point_at(vessel, arc)
        return VesselSample(
            vessel=vessel,
            arc_mm=arc,
            point_mm=points[0],
            radius_mm=float(radii[0]),
            finder=finder,
        )

    def sample_start(
        self, vasculature: Vasculature, rng, pathfinder: Pathfinder | None = None
    ) -> VesselSample:
        """A start point drawn uniformly in arc length over the start vessel's sampling set."""
        return self._sample(vasculature, "start", rng, pathfinder)

    def sample_target(
        self, vasculature: Vasculature, rng, pathfinder: Pathfinder | None = None
    ) -> VesselSample:
        """A target point drawn uniformly in arc length over the target vessel's sampling set."""
        return self._sample(vasculature, "target", rng, pathfinder)


def target_reached(tip_points_mm, target_point_mm, target_radius_mm) -> np.ndarray:
    """Whether each tip (N, 3) is within the target's cross-section: |tip - target| <= radius at the target.

    `target_point_mm` is (3,) or (N, 3); `target_radius_mm` a scalar or (N,), in mm.
    """
    tips = np.asarray(tip_points_mm, dtype=np.float64)
    if tips.ndim == 1:
        tips = tips[None, :]
    if tips.ndim != 2 or tips.shape[1] != 3:
        raise ValueError(f"tip_points_mm must have shape (N, 3), got {np.shape(tip_points_mm)}")
    target = np.asarray(target_point_mm, dtype=np.float64)
    if target.shape not in ((3,), tips.shape):
        raise ValueError(f"target_point_mm must have shape (3,) or {tips.shape}, got {target.shape}")
    radius = np.asarray(target_radius_mm, dtype=np.float64)
    if radius.shape not in ((), (len(tips),)) or not np.all(np.isfinite(radius) & (radius > 0.0)):
        raise ValueError(
            f"target_radius_mm must be a positive scalar or ({len(tips)},) array, got {target_radius_mm!r}"
        )
    return np.linalg.norm(tips - target, axis=-1) <= radius


_TASK_LIST = (
    Task(
        "A1",
        0,
        "right_common_iliac",
        "descending_thoracic_aorta",
        target_window=TOP_OF_DESCENDING_AORTA,
        description="right common iliac -> top of the descending aorta",
    ),
    Task(
        "A2L",
        1,
        "descending_thoracic_aorta",
        "left_common_carotid",
        start_window=TOP_OF_DESCENDING_AORTA,
        description="top of the descending aorta -> left common carotid",
    ),
    Task(
        "A2R",
        2,
        "descending_thoracic_aorta",
        "right_common_carotid",
        start_window=TOP_OF_DESCENDING_AORTA,
        description="top of the descending aorta -> right common carotid (through the brachiocephalic trunk)",
    ),
    Task(
        "A3L",
        3,
        "left_common_carotid",
        "left_internal_carotid",
        description="left common carotid -> left internal carotid",
    ),
    Task(
        "A3R",
        4,
        "right_common_carotid",
        "right_internal_carotid",
        description="right common carotid -> right internal carotid",
    ),
)

#: The five tasks by name, in the paper's order (`Task.index` is the position here).
TASKS: dict[str, Task] = {task.name: task for task in _TASK_LIST}
TASK_NAMES: tuple[str, ...] = tuple(TASKS)


#: Keys of a task given in config by its vessels (`task_from_spec`), and whether each is required.
TASK_SPEC_KEYS: dict[str, bool] = {
    "name": True,
    "start": True,
    "target": True,
    "start_window": False,
    "target_window": False,
    "description": False,
}


def task_from_spec(spec, index: int) -> Task:
    """The task at position `index` of a task list: a shipped task's name, or a mapping with `name`,
    `start` and `target` vessels and optional `start_window` / `target_window` arc fractions.

    `Task.index`, the value of the environment's "task_index", is the position in the list, so a
    task embedding has one row per task actually used.
    """
    if isinstance(spec, str):
        return dataclasses.replace(get_task(spec), index=index)
    if not isinstance(spec, Mapping):
        raise ValueError(
            f"task {spec!r} is invalid; give a task name ({', '.join(TASK_NAMES)}) or a mapping with "
            f"keys {', '.join(TASK_SPEC_KEYS)} (e.g. {{name: LVA, start: aortic_arch, target: left_vertebral}})"
        )
    unknown = sorted(set(spec) - set(TASK_SPEC_KEYS))
    missing = [key for key, required in TASK_SPEC_KEYS.items() if required and key not in spec]
    if unknown or missing:
        raise ValueError(
            f"task {dict(spec)!r}: unknown key(s) {unknown} and missing key(s) {missing}; "
            f"valid keys are {', '.join(TASK_SPEC_KEYS)} (name, start and target required)"
        )
    name = spec["name"]
    if isinstance(name, str) and name.strip().lower() in {t.lower() for t in TASK_NAMES}:
        raise ValueError(f"task {dict(spec)!r}: {name!r} is a shipped task's name; give the new task its own name")
    return Task(
        name,
        index,
        spec["start"],
        spec["target"],
        start_window=tuple(spec.get("start_window", (0.0, 1.0))),
        target_window=tuple(spec.get("target_window", (0.0, 1.0))),
        description=str(spec.get("description", f"{spec['start']} -> {spec['target']}")),
    )


def resolve_tasks(specs) -> tuple[Task, ...]:
    """The tasks of a task list (`task_from_spec` for each), with distinct names, indexed by position."""
    specs = [specs] if isinstance(specs, str | Mapping) else list(specs)
    if not specs:
        raise ValueError(f"tasks must name at least one task, e.g. one of {', '.join(TASK_NAMES)}")
    tasks = tuple(task_from_spec(spec, index) for index, spec in enumerate(specs))
    names = [task.name for task in tasks]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"tasks {names} repeat {repeated}; every task needs its own name")
    return tasks


def task_name(spec) -> str:
    """The name of a task spec (`task_from_spec`'s input, or `task_spec`'s output)."""
    return str(spec["name"]) if isinstance(spec, Mapping) else str(spec)


def task_spec(task: Task):
    """What `task_from_spec` reads back: a shipped task's name, else its mapping (plain data for configs)."""
    if task.name in TASKS and dataclasses.replace(TASKS[task.name], index=task.index) == task:
        return task.name
    return {
        "name": task.name,
        "start": task.start_vessel,
        "target": task.target_vessel,
        "start_window": list(task.start_window),
        "target_window": list(task.target_window),
        "description": task.description,
    }


def get_task(name: str) -> Task:
    """The task called `name` (A1, A2L, A2R, A3L or A3R; case-insensitive)."""
    if isinstance(name, str):
        for task_name, task in TASKS.items():
            if task_name.lower() == name.strip().lower():
                return task
    raise ValueError(f"unknown task {name!r}; valid tasks are {', '.join(TASK_NAMES)}")
