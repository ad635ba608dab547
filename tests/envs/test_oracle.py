"""The privileged oracle (`envs/oracle.py`): its shadow copy is the real simulator, and it solves a
branch-selecting task that the rule-based controller does not."""

import math

import pytest
import torch

from algos.evaluation import run_episodes
from envs.config import EnvConfig
from envs.oracle import OracleConfig, SimulatorOracle
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match=r"OracleConfig.replan_every = 9 is invalid; must be an int in \[1, horizon"):
        OracleConfig(horizon_steps=8, replan_every=9)
    with pytest.raises(ValueError, match="OracleConfig.candidates = 2 is invalid"):
        OracleConfig(candidates=2)
    with pytest.raises(TypeError, match="needs a ThromboNavEnv"):
        SimulatorOracle(object())


def test_a_shadow_row_steps_exactly_as_its_source_environment():
    """Every shadow row starts from its environment's whole state: same actions, bitwise the same step."""
    env = ThromboNavEnv(batch_size=[2], config=EnvConfig(patients=("P01", "P02"), tasks=("A2L", "A3R")), seed=5)
    env.reset()
    oracle = SimulatorOracle(env, OracleConfig(candidates=4, horizon_steps=2, replan_every=2))
    push = torch.zeros(2, ACTION_DIM, dtype=torch.float64)
    push[:, 0], push[:, 2], push[:, 3] = 0.5, 1.0, 0.4
    for _ in range(3):  # move away from the relaxed start, so velocities and contacts are non-trivial
        env.sim.step(push[:, [0, 2]] * 40.0, push[:, [1, 3]] * math.pi, env.config.dt)
    oracle._load_shadow()
    rows = torch.repeat_interleave(push, 4, dim=0)
    for _ in range(2):
        env.sim.step(push[:, [0, 2]] * 40.0, push[:, [1, 3]] * math.pi, env.config.dt)
        oracle.shadow.step(rows[:, [0, 2]] * 40.0, rows[:, [1, 3]] * math.pi, env.config.dt)
    expected = torch.repeat_interleave(env.sim.x, 4, dim=0)
    assert torch.equal(oracle.shadow.x, expected), float((oracle.shadow.x - expected).abs().max())
    tips = oracle.shadow.path_length_mm(oracle.shadow.wire_tip().float())
    assert torch.equal(tips, torch.repeat_interleave(env.sim.path_length_mm(env.sim.wire_tip().float()), 4))


def test_the_oracle_enters_the_brachiocephalic_trunk_and_reaches_the_right_cca():
    """A2R in P01, from the paper's starts (top of the descending aorta): the rule-based controller
    reaches 0 of these 8 episodes (BENCHMARKS.md, "Which tasks can be solved")."""
    config = EnvConfig(tasks=("A2R",), patients=("P01",), augment=False, episode_schedule="balanced")
    env = ThromboNavEnv(batch_size=[8], config=config, seed=0)
    records, _ = run_episodes(env, SimulatorOracle(env, OracleConfig(seed=0)), 8, 0)
    successes = sum(r["episode_success"] > 0.5 for r in records)
    assert successes >= 7, f"the oracle reached {successes} of 8 A2R targets in P01; expected >= 7"
