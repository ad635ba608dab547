"""The benchmark adapters and timing loop run: our TD-MPC2 and torchrl's port plan and update through
one interface (`algos.tdmpc2.side_by_side`), and `algos.benchmarking` times a real collect -> update loop.

Smoke tests: they prove the benchmarks still run after a torch or torchrl upgrade; the rates
themselves are measured by the scripts, never asserted."""

from __future__ import annotations

import math

import pytest
import torch

from algos.benchmarking import PhaseTimes, time_agent_phases, timed_calls, wall_clock
from algos.registry import make_agent
from algos.replay import make_replay_buffer
from algos.tdmpc2.config import TdMpc2Config
from algos.tdmpc2.side_by_side import Ours, TorchRLPort
from algos.training import compose_config, env_config_from_config, make_env
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM

SMALL_PLANNER = {"model_size": "1M", "num_samples": 16, "num_elites": 4, "num_pi_trajs": 2, "iterations": 1}


@pytest.mark.parametrize("framework", [Ours, TorchRLPort], ids=["ours", "torchrl"])
def test_framework_plans_and_updates(framework):
    torch.manual_seed(0)
    adapter = framework(TdMpc2Config.from_dict(SMALL_PLANNER), torch.device("cpu"), batch_size=4)
    acted = adapter.policy(adapter.acting_input(2))
    action = acted["action"]
    assert action.shape == (2, ACTION_DIM) and torch.isfinite(action).all(), f"{adapter.name}: action {action}"
    before = [p.detach().clone() for p in _parameters(adapter)]
    first, mean = timed_calls(lambda: adapter.update(adapter.update_batch()), repeats=1, warmup=1, device="cpu")
    assert first > 0 and mean > 0
    moved = sum(not torch.equal(a, p) for a, p in zip(before, _parameters(adapter), strict=True))
    assert moved > 0, f"{adapter.name}: two updates changed no parameter"
    assert adapter.num_parameters > 0


def _parameters(adapter):
    if isinstance(adapter, Ours):
        return list(adapter.agent.model.parameters())
    return [p for group in adapter.stepper.optimizer_model.param_groups for p in group["params"]]


def test_training_phases_time_a_real_collect_and_update_loop():
    cfg = compose_config(["algo=sac", "experiment=smoke", "run_dir=unused"])
    agent = make_agent("sac", cfg["algo"]["agent"], obs_dim=OBS_DIM, action_dim=ACTION_DIM, num_tasks=NUM_TASKS)
    env = make_env(env_config_from_config(cfg), 2, "cpu", 0, agent)
    steps = agent.sequence_length + 1
    buffer = make_replay_buffer(4 * 2 * steps, 2, agent.sequence_length, 4)
    phases = time_agent_phases(
        env,
        agent,
        buffer,
        steps_per_env=steps,
        updates_per_batch=2,
        batches=2,
        clock=wall_clock("cpu"),
    )
    env.close()
    assert isinstance(phases, PhaseTimes)
    assert phases.env_steps == 2 * 2 * steps and phases.updates == 4, phases
    assert len(buffer) == 3 * 2 * steps, "the warm-up and both timed batches are stored"
    for rate in (phases.collect_steps_per_s, phases.updates_per_s, phases.loop_steps_per_s):
        assert math.isfinite(rate) and rate > 0, phases
