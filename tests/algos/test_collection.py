"""Trajectory datasets from a checkpoint (`algos/collection.py`, run by `scripts/collect.py`)."""

from dataclasses import asdict

import pytest
import torch

from algos.checkpoint import save_checkpoint
from algos.collection import collect_dataset
from algos.registry import make_agent
from algos.replay import DatasetError, load_trajectory_dataset, make_replay_buffer, remap_task_index
from algos.training import seed_buffer_from
from envs.config import EnvConfig
from envs.tasks import TASK_NAMES

AGENT = {"lstm_hidden_size": 8, "head_hidden_sizes": [16], "burn_in": 1, "horizon": 3}


def test_collect_writes_a_dataset_that_seeds_a_buffer(tmp_path):
    torch.manual_seed(0)
    agent = make_agent("sac", AGENT, obs_dim=30, action_dim=4, num_tasks=1)  # one task: one embedding row
    env_config = EnvConfig(tasks=("A3R",), patients=("P01",), max_steps=5, max_start_target_path_mm=60.0)
    payload = {
        "algo": "sac",
        "algo_config": AGENT,
        "env_config": asdict(env_config),
        "agent": agent.state_dict(),
        "counters": {"env_steps": 123},
    }
    save_checkpoint(tmp_path / "best.pt", payload)
    result = collect_dataset(tmp_path / "best.pt", tmp_path / "ds", episodes=3, num_envs=2, seed=5)
    data, meta = load_trajectory_dataset(tmp_path / "ds", expected_obs_dim=30, expected_action_dim=4)
    assert meta["num_episodes"] == 3 and meta["config"]["trained_env_steps"] == 123, meta
    assert meta["config"]["env_config"]["tasks"] == ["A3R"], meta["config"]["env_config"]["tasks"]
    assert meta["task_names"] == ["A3R"] and set(data["task_index"].tolist()) == {0}, meta["task_names"]
    # seeding a five-task run moves the single task's index 0 to A3R's position there, by name
    moved = remap_task_index(data.clone(), meta, TASK_NAMES, tmp_path / "ds")
    assert set(moved["task_index"].tolist()) == {TASK_NAMES.index("A3R")}
    with pytest.raises(DatasetError, match=r"task\(s\) \['A3R'\], which this run lacks"):
        remap_task_index(data.clone(), meta, ("A1", "A2L"), tmp_path / "ds")
    assert data.shape[0] == result["transitions"], f"{data.shape[0]} stored vs {result['transitions']} reported"
    done = data["next", "done"].reshape(-1)
    assert done[-1] and int(done.sum()) == 3, f"dataset episode ends {done.nonzero().flatten().tolist()}"
    assert data["is_init"].reshape(-1)[0], "first transition should start an episode"
    buffer = make_replay_buffer(1000, 2, agent.sequence_length, 4)
    added = seed_buffer_from(buffer, tmp_path / "ds", num_envs=2, extra_keys=agent.recurrent_keys)
    assert added == len(buffer) == 2 * (data.shape[0] // 2), f"added {added}, buffer {len(buffer)}"
    with pytest.raises(DatasetError, match="already exists"):
        collect_dataset(tmp_path / "best.pt", tmp_path / "ds", episodes=1, num_envs=2)


def test_a_demonstrator_records_the_checkpoints_task_instead_of_its_agent(tmp_path):
    """The scripted controller records A1 (which it solves) in the checkpoint's own env settings."""
    agent = make_agent("sac", AGENT, obs_dim=30, action_dim=4, num_tasks=1)
    env_config = EnvConfig(tasks=("A1",), patients=("P01",), max_steps=60, start_within_path_mm=60.0)
    payload = {"algo": "sac", "algo_config": AGENT, "env_config": asdict(env_config), "agent": agent.state_dict()}
    save_checkpoint(tmp_path / "best.pt", {**payload, "counters": {"env_steps": 1}})
    result = collect_dataset(tmp_path / "best.pt", tmp_path / "ds", episodes=2, num_envs=2, demonstrator="scripted")
    _, meta = load_trajectory_dataset(tmp_path / "ds", expected_obs_dim=30, expected_action_dim=4)
    assert meta["config"]["demonstrator"] == "scripted" and meta["task_names"] == ["A1"], meta["config"]
    assert result["summary"]["A1"]["success_rate"] == 1.0, result["summary"]["A1"]
    with pytest.raises(ValueError, match="demonstrator = 'expert' is invalid; must be one of"):
        collect_dataset(tmp_path / "best.pt", tmp_path / "ds2", episodes=1, demonstrator="expert")
