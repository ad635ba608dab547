"""Starts relaxed ahead of their resets (`EnvConfig.presettle_episodes`) give the same episodes, bit for bit."""

import numpy as np
import pytest
import torch

from envs.config import EnvConfig
from envs.relaxed_starts import RelaxedStarts
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


def _run(presettle: bool, steps: int = 10):
    # 3-step episodes: every env resets three times, mostly into a start relaxed ahead.
    # Both draw ahead (the same episodes either way), so only where the relaxation runs differs.
    config = EnvConfig(
        patients=("P01", "P02"), tasks=("A1", "A3R"), max_steps=3, predraw_episodes=True, presettle_episodes=presettle
    )
    env = ThromboNavEnv(batch_size=[3], config=config, seed=5)
    gen = torch.Generator().manual_seed(2)
    td = env.reset()
    states = []
    for _ in range(steps):
        td["action"] = torch.rand(3, ACTION_DIM, generator=gen) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
        states.append(torch.cat([env.sim.x.flatten(1), td["observation"].double()], 1))
    return torch.stack(states), env


def test_relaxed_ahead_starts_are_the_reset_relaxation(monkeypatch):
    copied = []
    original = RelaxedStarts.reset_from

    def spy(self, sim, env_ids, *args):
        copied.extend(np.asarray(env_ids).tolist())
        return original(self, sim, env_ids, *args)

    monkeypatch.setattr(RelaxedStarts, "reset_from", spy)
    relaxed_ahead, env = _run(True)
    relaxed_at_reset, _ = _run(False)
    assert len(copied) >= 6, f"only {len(copied)} resets used a start relaxed ahead"
    diff = (relaxed_ahead - relaxed_at_reset).abs().max().item()
    assert torch.equal(relaxed_ahead, relaxed_at_reset), f"relaxed-ahead episodes differ by {diff:.3g}"


def test_presettle_needs_the_predraw():
    needs = "presettle_episodes = True is invalid; must be False while predraw_episodes = False"
    with pytest.raises(ValueError, match=needs):
        EnvConfig(presettle_episodes=True, predraw_episodes=False)
    with pytest.raises(ValueError, match="presettle_episodes = 'yes' is invalid; must be True or False"):
        EnvConfig(presettle_episodes="yes")
