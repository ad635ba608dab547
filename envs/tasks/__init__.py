"""Navigation tasks: the paper's five MT phases (A1, A2L, A2R, A3L, A3R), their sampling and success test."""

from envs.tasks.tasks import (
    MIN_SAMPLING_LENGTH_MM,
    TASK_NAMES,
    TASK_SPEC_KEYS,
    TASKS,
    TOP_OF_DESCENDING_AORTA,
    Task,
    VesselSample,
    get_task,
    resolve_tasks,
    target_reached,
    task_from_spec,
    task_name,
    task_spec,
)

__all__ = [
    "MIN_SAMPLING_LENGTH_MM",
    "TASKS",
    "TASK_NAMES",
    "TASK_SPEC_KEYS",
    "TOP_OF_DESCENDING_AORTA",
    "Task",
    "VesselSample",
    "get_task",
    "resolve_tasks",
    "target_reached",
    "task_from_spec",
    "task_name",
    "task_spec",
]
