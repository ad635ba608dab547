"""Synthetic per-episode records (the shape `algos.evaluation.run_episodes` returns) for study tests."""

import numpy as np

from envs.tasks import TASK_NAMES


def synthetic_records(success_by_task, patients=("P01", "P02"), per_pair=4, seed=0, time_offset_s=0.0):
    """Records of len(patients) * len(success_by_task) * per_pair episodes in balanced order.

    `success_by_task` maps task name -> success probability; procedure times are 5 + task number
    + `time_offset_s` plus noise, path ratios 1 on success and uniform in [0, 0.8) otherwise.
    The starts depend only on the episode index (not on `seed`), so two calls are the same episodes.
    """
    rng = np.random.default_rng(seed)
    tasks = list(success_by_task)
    records = []
    for index in range(len(patients) * len(tasks) * per_pair):
        pair = index % (len(patients) * len(tasks))
        patient, task = patients[pair // len(tasks)], tasks[pair % len(tasks)]
        success = float(rng.random() < success_by_task[task])
        start = np.random.default_rng([7, index]).uniform(0, 100, 4)
        records.append(
            {
                "episode_index": index,
                "env_id": index % 4,
                "episode_number": index // 4,
                "task": task,
                "task_index": TASK_NAMES.index(task),
                "patient": patient,
                "initial_path_length_mm": float(start[0]),
                "start_tip_x_mm": float(start[1]),
                "start_tip_y_mm": float(start[2]),
                "start_tip_z_mm": float(start[3]),
                "episode_success": success,
                "episode_procedure_time_s": 5.0 + TASK_NAMES.index(task) + time_offset_s + float(rng.normal(0, 1))
                if success
                else 0.0,
                "episode_path_ratio": 1.0 if success else float(rng.uniform(0, 0.8)),
                "episode_trajectory_length_mm": float(rng.uniform(50, 200)),
                "episode_mean_tip_force_n": float(rng.uniform(0.0, 0.2)),
                "episode_peak_tip_force_n": float(rng.uniform(0.2, 1.0)),
                "episode_fault": 0.0,
                "episode_steps": float(rng.integers(10, 200)),
            }
        )
    return records
