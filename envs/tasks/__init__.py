"""Navigation tasks: the paper's five MT phases (A1, A2L, A2R, A3L, A3R), their sampling and success test."""

from envs.tasks.tasks import (
    MIN_SAMPLING_LENGTH_MM,
    TASK_NAMES,
    TASKS,
    TOP_OF_DESCENDING_AORTA,
    Task,
    VesselSample,
    get_task,
    target_reached,
)

__all__ = [
    "MIN_SAMPLING_LENGTH_MM",
    "TASKS",
    "TASK_NAMES",
    "TOP_OF_DESCENDING_AORTA",
    "Task",
    "VesselSample",
    "get_task",
    "target_reached",
]
