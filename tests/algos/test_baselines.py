"""Baselines that learn nothing (`algos/baselines.py`): the constant push, chosen on training episodes."""

from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from algos.baselines import BASELINES, ConstantPolicy, baseline_policy, choose_push, push_name
from algos.evaluation import run_episodes
from envs.config import EnvConfig
from envs.thrombonav_env import ThromboNavEnv


def test_a_constant_policy_writes_its_action_everywhere_and_refuses_bad_actions():
    td = ConstantPolicy([0.3, 0.0, 1.0, 0.0])(TensorDict({}, batch_size=[3]))
    assert torch.equal(td["action"], torch.tensor([[0.3, 0.0, 1.0, 0.0]] * 3))
    with pytest.raises(ValueError, match=r"4 finite values in \[-1, 1\], got \[2.0, 0.0, 1.0, 0.0\]"):
        ConstantPolicy([2.0, 0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="4 finite values"):
        ConstantPolicy([0.0, 1.0])
    with pytest.raises(ValueError, match="baseline 'pull' is unknown; valid: " + ", ".join(BASELINES)):
        baseline_policy("pull", None, 0)
    with pytest.raises(ValueError, match="the push baseline needs its action"):
        baseline_policy("push", None, 0)


def test_the_push_is_the_candidate_that_succeeds_most_on_training_episodes():
    """A3R in P01 from 40 mm: a forward push solves most episodes, standing still none."""
    config = EnvConfig(tasks=("A3R",), patients=("P01",), start_within_path_mm=40.0, max_steps=20)
    candidates = ((0.0, 0.0, 0.0, 0.0), (0.3, 0.0, 1.0, 0.0), (0.0, 0.0, -1.0, 0.0))
    action, rates = choose_push(config, episodes=8, num_envs=8, candidates=candidates)
    assert action == (0.3, 0.0, 1.0, 0.0), (action, rates)
    assert list(rates) == [push_name(c) for c in candidates]
    assert rates[push_name(action)] >= 0.5 and rates[push_name(candidates[0])] == 0.0, rates
    # chosen on training draws (random schedule, augmentation on), not on the balanced evaluation episodes
    evaluation = replace(config, episode_schedule="balanced", augment=False)
    env = ThromboNavEnv(batch_size=[8], config=evaluation, seed=1_000_003)
    records, _ = run_episodes(env, baseline_policy("push", env, 0, action), 8, 1_000_003)
    assert sum(r["episode_success"] > 0.5 for r in records) >= 4, [r["episode_success"] for r in records]
    with pytest.raises(ValueError, match="episodes = 0 is invalid"):
        choose_push(config, episodes=0)
