"""The balanced episode schedule (`EnvConfig.episode_schedule`, `envs/thrombonav_env.py`)."""

from collections import Counter

import pytest
import torch

from envs.config import EnvConfig
from envs.tasks import TASK_NAMES
from envs.thrombonav_env import ThromboNavEnv, balanced_pair

# One patient keeps the wall field small (shared with the other env tests through the cache).
PATIENTS = ("P01",)


@pytest.mark.parametrize(("episodes", "patients", "tasks"), [(250, 10, 5), (100, 2, 5), (7, 1, 5), (13, 3, 2)])
def test_balanced_pairs_cover_every_patient_and_task_equally(episodes, patients, tasks):
    counts = Counter(balanced_pair(g, patients, tasks) for g in range(episodes))
    every = {(p, t) for p in range(patients) for t in range(tasks)}
    low, high = episodes // len(every), -(-episodes // len(every))
    assert set(counts) <= every, f"pairs outside the grid: {sorted(set(counts) - every)}"
    assert all(low <= counts.get(pair, 0) <= high for pair in every), (
        f"{episodes} episodes over {len(every)} pairs: counts {dict(counts)}, expected each in [{low}, {high}]"
    )
    first_tasks = {balanced_pair(g, patients, tasks)[1] for g in range(min(tasks, episodes))}
    assert first_tasks == set(range(min(tasks, episodes))), f"first episodes cover tasks {sorted(first_tasks)}"


def episodes_by_index(num_envs, resets, **options):
    """{global index: (task, start tip, target, initial path length)} of `resets` full resets."""
    config = EnvConfig(patients=PATIENTS, episode_schedule="balanced", augment=False, **options)
    env = ThromboNavEnv(batch_size=[num_envs], config=config, seed=11)
    out = {}
    for reset in range(resets):
        td = env.reset()
        for env_id in range(num_envs):
            out[reset * num_envs + env_id] = (
                int(td["task_index"][env_id]),
                td["tip_position_mm"][env_id].clone(),
                td["observation"][env_id, 24:26].clone(),
                float(td["path_length_mm"][env_id]),
            )
    return out


def test_balanced_episodes_do_not_depend_on_the_number_of_environments():
    two = episodes_by_index(2, 3, max_steps=5)
    three = episodes_by_index(3, 2, max_steps=5)
    assert sorted(two) == sorted(three) == list(range(6)), (sorted(two), sorted(three))
    for index in range(6):
        task_a, tip_a, target_a, path_a = two[index]
        task_b, tip_b, target_b, path_b = three[index]
        assert task_a == task_b == index % len(TASK_NAMES), f"episode {index}: tasks {task_a}, {task_b}"
        assert torch.allclose(tip_a, tip_b, atol=1e-4), f"episode {index}: start tips {tip_a} vs {tip_b}"
        assert torch.allclose(target_a, target_b, atol=1e-6), f"episode {index}: targets {target_a} vs {target_b}"
        assert abs(path_a - path_b) < 1e-3, f"episode {index}: initial path length {path_a} vs {path_b} mm"
    targets = {tuple(two[i][2].tolist()) for i in range(6)}
    assert len(targets) == 6, f"only {len(targets)} distinct targets in 6 episodes: the draws are not per episode"


def test_unknown_schedule_is_named():
    expected = r"episode_schedule = 'cyclic' is invalid; must be one of \('random', 'balanced'\)"
    with pytest.raises(ValueError, match=expected):
        EnvConfig(episode_schedule="cyclic")
