"""TD-MPC2's world model learns the rare success it is rewarded for: the goal of issue 28, not met yet.

A fixed dataset of real episodes (A3R in P01 from 40 mm, 20 steps, a noisy forward push: about 4%
of its transitions reach the target, terminal, reward +1) trains a small TD-MPC2 for a few hundred
updates; then its reward head and its termination head (on one dynamics step, as the planner reads
it) are read along held-out episodes (`algos.tdmpc2.diagnostics.episode_predictions`).

The success is observable: the wire tip's image-plane distance to the target alone tells the
terminal transitions apart with an AUROC of 0.93, and a plain MLP on (observation, action) reaches
0.91. Today's world model does not: its termination head stays at the base rate (p about 0.05
everywhere) and the +1 is missed (error about 1.0). The best candidates measured so far
(`spread_episode_ends` with `ground_heads`) reach an AUROC of about 0.8 with a degraded dense
reward (BENCHMARKS.md, "Where the success signal was lost"), so the test is a strict expected
failure: it fails today, and it starts failing CI the day a change passes it, to be flipped then.
"""

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from algos.evaluation import run_episodes
from algos.replay import SEGMENT_END_KEY, TRANSITION_KEYS, add_trajectories, make_replay_buffer, sample_sequences
from algos.tdmpc2.agent import TdMpc2Agent
from algos.tdmpc2.diagnostics import episode_predictions, split_episodes
from algos.training import make_env
from envs.config import EnvConfig, RewardConfig
from tests.algos.tdmpc2_configs import small_tdmpc2

UPDATES = 600
ENV = EnvConfig(
    tasks=("A3R",),
    patients=("P01",),
    max_steps=20,
    max_start_target_path_mm=40.0,
    reward=RewardConfig(step=-0.00015, path=-0.01, target=1.0),
)


class NoisyPush(TensorDictModuleBase):
    """A forward push with Gaussian noise on every action dimension (varied actions, some successes)."""

    in_keys: list = []
    out_keys: list = ["action"]

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict):
        n = tensordict.batch_size[0]
        push = torch.tensor([0.3, 0.0, 1.0, 0.0]).expand(n, 4)
        noise = 0.6 * torch.randn(n, 4, generator=self.generator)
        return tensordict.set("action", (push + noise).clamp(-1.0, 1.0))


def episodes(count: int, seed: int):
    keys = [k for k in TRANSITION_KEYS if k != SEGMENT_END_KEY]
    return run_episodes(make_env(ENV, 16, "cpu", seed, None), NoisyPush(seed), count, seed, record_keys=keys)


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties count half)."""
    above = (positive[:, None] > negative[None, :]).mean()
    return float(above + 0.5 * (positive[:, None] == negative[None, :]).mean())


@pytest.fixture(scope="module")
def data():
    return episodes(160, 11), episodes(64, 12)


def trained_heads(data, width: int = 32, updates: int = UPDATES, seed: int = 0, **overrides):
    """Train a small TD-MPC2 (`TdMpc2Config` overrides) on the training episodes; read its heads
    along the test episodes (also `scripts/terminal_heads_ab.py`'s readout)."""
    (train_records, train_steps), (test_records, test_steps) = data
    torch.manual_seed(seed)
    agent = TdMpc2Agent(small_tdmpc2(width, **overrides), 30, 4, 1)
    buffer = make_replay_buffer(20_000, 16, agent.sequence_length, 64)
    add_trajectories(buffer, train_steps, num_columns=16)
    for _ in range(updates):
        agent.update(sample_sequences(buffer, agent.sequence_length))
    predictions = [episode_predictions(agent, steps) for _, steps in split_episodes(test_records, test_steps)]
    joined = {key: np.concatenate([p[key] for p in predictions]) for key in predictions[0]}
    terminal = joined["terminated"] > 0.5
    assert 10 <= terminal.sum() <= 0.1 * terminal.size, f"{terminal.sum()} terminals in {terminal.size} steps"
    error = np.abs(joined["predicted_reward"] - joined["reward"])
    p = joined["termination_probability"]
    return {
        "reward_error_at_success": float(error[terminal].mean()),
        "reward_error_elsewhere": float(error[~terminal].mean()),
        "termination_auroc": auroc(p[terminal], p[~terminal]),
        "p_at_success": float(p[terminal].mean()),
        "p_elsewhere": float(p[~terminal].mean()),
    }


@pytest.mark.xfail(strict=True, reason="issue 28: no candidate yet reaches these goals (BENCHMARKS.md)")
def test_the_world_model_predicts_the_rare_success_and_the_end_of_the_episode(data):
    heads = trained_heads(data, spread_episode_ends=True, ground_heads=True)
    assert heads["reward_error_at_success"] <= 0.4, heads
    assert heads["termination_auroc"] >= 0.9, heads
    assert heads["p_at_success"] >= 0.5 and heads["p_elsewhere"] <= 0.1, heads
    assert heads["reward_error_elsewhere"] <= 0.1, heads  # the dense reward stays fitted
