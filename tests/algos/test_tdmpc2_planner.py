"""Batched MPPI (`algos/tdmpc2/planner.py`) on a hand-written model with a known optimum."""

import pytest
import torch
from torch import nn

from algos.tdmpc2.planner import MPPIPlanner

HORIZON, ACTION_DIM = 3, 2


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/algos/conftest.py


class LinearQuadraticModel(nn.Module):
    """z' = A z + B a, r = -(z'Qz + a'Ra), terminal value -z'Pz; the policy prior proposes zeros."""

    def __init__(self, terminal_after_first_step: bool = False):
        super().__init__()
        self.A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
        self.B = torch.tensor([[0.3, 0.0], [0.5, 0.5]])
        self.Q, self.R, self.P = 200 * torch.eye(2), 100 * torch.eye(2), 400 * torch.eye(2)
        self.terminal_after_first_step = terminal_after_first_step
        self.calls = 0

    def next(self, z, action, task_vec):
        return z @ self.A.T + action @ self.B.T

    def predict_reward(self, z, action, task_vec):
        self.calls += 1
        return -((z @ self.Q) * z).sum(-1, keepdim=True) - ((action @ self.R) * action).sum(-1, keepdim=True)

    def predict_termination(self, z, task_vec):
        if not self.terminal_after_first_step:
            return None
        return torch.ones(z.shape[0], 1)

    def pi(self, z, task_vec, mask):
        zeros = torch.zeros(z.shape[0], ACTION_DIM)
        return zeros, zeros, None, None

    def q_value(self, z, action, task_vec, reduction="avg"):
        return -((z @ self.P) * z).sum(-1, keepdim=True)


def analytic_optimum(model, z0, gamma):
    """argmax of the (concave quadratic) imagined return over the stacked actions, by Newton's step."""

    def ret(u):
        z, total, weight = z0[None], 0.0, 1.0
        for t in range(HORIZON):
            a = u[t * ACTION_DIM : (t + 1) * ACTION_DIM][None]
            total = total + weight * model.predict_reward(z, a, None)[0, 0]
            z, weight = model.next(z, a, None), weight * gamma
        return total + weight * model.q_value(z, None, None)[0, 0]

    u0 = torch.zeros(HORIZON * ACTION_DIM)
    hess = torch.autograd.functional.hessian(ret, u0)
    grad = torch.autograd.functional.jacobian(ret, u0)
    return torch.linalg.solve(hess, -grad).reshape(HORIZON, ACTION_DIM)


def plan(planner, z0, gamma, is_init=True, prev_mean=None, mask=None, explore=False):
    num_envs = z0.shape[0]
    prev_mean = torch.zeros(num_envs, HORIZON, ACTION_DIM) if prev_mean is None else prev_mean
    mask = torch.ones(num_envs, ACTION_DIM) if mask is None else mask
    is_init = torch.full((num_envs,), is_init)
    return planner(z0, None, mask, torch.full((num_envs, 1), gamma), prev_mean, is_init, explore)


def test_finds_analytic_optimum_for_every_environment_at_once():
    torch.manual_seed(0)
    model, gamma = LinearQuadraticModel(), 0.9
    z0 = (torch.rand(16, 2) * 2 - 1) * 0.5
    optimum = torch.stack([analytic_optimum(model, z, gamma) for z in z0])
    assert optimum.abs().max() < 0.9, "test setup: the optimum must lie inside the action box"
    planner = MPPIPlanner(model, ACTION_DIM, horizon=HORIZON, iterations=20, num_pi_trajs=0)
    model.calls = 0
    action, mean = plan(planner, z0, gamma)
    mean_err = (mean - optimum).abs().max().item()
    action_err = (action - optimum[:, 0]).abs().max().item()
    assert mean_err < 0.03, f"planned mean off the optimum by {mean_err:.4f} (tolerance 0.03)"
    assert action_err < 0.15, f"executed action off the optimum by {action_err:.4f} (tolerance 0.15)"
    # one model call per imagined step for all 16 x 512 samples: batched, no loop over environments
    assert model.calls == 20 * HORIZON, f"{model.calls} reward calls, expected {20 * HORIZON}"
    # in groups of at most 6 environments (memory bound): 3 groups, the same optimum
    planner.max_envs, model.calls = 6, 0
    action, mean = plan(planner, z0, gamma)
    mean_err = (mean - optimum).abs().max().item()
    assert mean_err < 0.03, f"grouped planning: mean off the optimum by {mean_err:.4f} (tolerance 0.03)"
    assert model.calls == 3 * 20 * HORIZON, f"{model.calls} reward calls in 3 groups, expected {3 * 20 * HORIZON}"


def test_default_settings_improve_on_the_prior():
    torch.manual_seed(1)
    model, gamma = LinearQuadraticModel(), 0.9
    z0 = (torch.rand(8, 2) * 2 - 1) * 0.5
    optimum = torch.stack([analytic_optimum(model, z, gamma) for z in z0])
    planner = MPPIPlanner(model, ACTION_DIM, horizon=HORIZON)  # 6 iterations, 512 samples, 24 prior trajectories
    _, mean = plan(planner, z0, gamma)
    err, prior_err = (mean - optimum).abs().mean().item(), optimum.abs().mean().item()
    assert err < 0.5 * prior_err, f"mean abs error {err:.3f}, prior (zero action) error {prior_err:.3f}"


def test_termination_masks_rewards_after_a_predicted_terminal():
    model = LinearQuadraticModel(terminal_after_first_step=True)
    planner = MPPIPlanner(model, ACTION_DIM, horizon=HORIZON)
    z = torch.tensor([[0.3, -0.2]])
    actions = torch.full((1, HORIZON, ACTION_DIM), 0.1)
    value = planner.estimate_value(z, actions, None, torch.ones(1, 2), torch.full((1, 1), 0.9))
    first_reward = model.predict_reward(z, actions[:, 0], None)
    assert torch.allclose(value, first_reward), (
        f"value {value.item():.5f}, expected first reward {first_reward.item():.5f}"
    )


def test_action_mask_and_warm_start():
    torch.manual_seed(2)
    model = LinearQuadraticModel()
    planner = MPPIPlanner(model, ACTION_DIM, horizon=HORIZON, iterations=2)
    z0 = torch.tensor([[0.4, 0.4], [0.4, 0.4]])
    mask = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    action, mean = plan(planner, z0, 0.9, mask=mask, explore=True)
    assert action[0, 1] == 0 and (mean[0, :, 1] == 0).all(), f"masked dim: action {action[0]}, mean {mean[0]}"
    # a continuing episode starts from the shifted previous mean: with 1 iteration, 1 elite and tiny std
    # the planner stays within min_std noise of it; a new episode ignores it
    planner = MPPIPlanner(
        model,
        ACTION_DIM,
        horizon=HORIZON,
        iterations=1,
        num_samples=4,
        num_elites=4,
        num_pi_trajs=0,
        min_std=1e-4,
        max_std=1e-4,
    )
    prev = torch.tensor([[[0.0, 0.0], [0.7, -0.7], [0.2, 0.2]]]).repeat(2, 1, 1)
    _, warm = plan(planner, z0, 0.9, is_init=False, prev_mean=prev)
    _, cold = plan(planner, z0, 0.9, is_init=True, prev_mean=prev)
    expected = torch.tensor([[0.7, -0.7], [0.2, 0.2], [0.0, 0.0]])
    assert torch.allclose(warm[0], expected, atol=1e-3), f"warm-started mean {warm[0].tolist()}, expected {expected}"
    assert cold.abs().max() < 1e-3, f"episode-start mean {cold[0].tolist()}, expected zeros"
