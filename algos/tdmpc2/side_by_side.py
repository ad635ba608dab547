"""Our TD-MPC2 and torchrl 0.15's TD-MPC2 port behind one interface, for side-by-side benchmarks.

`scripts/bench_tdmpc2.py` times both on the same planning calls, updates and training loop. Each
framework offers `policy` (acting on a TensorDict from the collector), `acting_input(E)`,
`update_batch()` (a replay-shaped batch of random transitions), `update(batch)`, its replay keys
and its parameter count. torchrl's port is built as its own trainer builds it, through torchrl's
private factories (`torchrl.trainers.algorithms.configs.modules._make_tdmpc2_*`), so a torchrl
upgrade that changes them fails `tests/algos/test_side_by_side.py`, not a benchmark on a GPU.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from tensordict import TensorDict

from algos.tdmpc2.agent import TdMpc2Agent
from algos.tdmpc2.config import TdMpc2Config
from envs.thrombonav_env import ACTION_DIM, NUM_TASKS, OBS_DIM


def random_sequences(batch: int, rows: int, device: torch.device, multitask: bool) -> TensorDict:
    """A [batch, rows] replay sample of random transitions (what the update sees, minus real data)."""
    data = {
        "observation": torch.randn(batch, rows, OBS_DIM),
        "action": torch.rand(batch, rows, ACTION_DIM) * 2 - 1,
        "is_init": torch.zeros(batch, rows, 1, dtype=torch.bool),
        "next": {
            "observation": torch.randn(batch, rows, OBS_DIM),
            "reward": torch.randn(batch, rows, 1) * 0.01,
            "terminated": torch.zeros(batch, rows, 1, dtype=torch.bool),
            "done": torch.zeros(batch, rows, 1, dtype=torch.bool),
        },
    }
    if multitask:
        data["task_index"] = torch.randint(0, NUM_TASKS, (batch, 1)).expand(batch, rows).clone()
    return TensorDict(data, [batch, rows]).to(device)


class _Contender:
    """What both sides share: acting inputs and update batches of their shapes (`multitask`: with task ids)."""

    multitask: bool
    device: torch.device
    batch_size: int
    sequence_length: int

    def acting_input(self, num_envs: int) -> TensorDict:
        """What the collector hands the policy: observations, tasks, episode flags, carried state."""
        data = {
            "observation": torch.randn(num_envs, OBS_DIM),
            "is_init": torch.zeros(num_envs, 1, dtype=torch.bool),
        }
        if self.multitask:
            data["task_index"] = torch.randint(0, NUM_TASKS, (num_envs,))
        td = TensorDict(data, [num_envs]).to(self.device)
        return td.update(self.primer.primers.zero((num_envs,)).to(self.device))

    def update_batch(self) -> TensorDict:
        return random_sequences(self.batch_size, self.sequence_length, self.device, multitask=self.multitask)


class Ours(_Contender):
    """algos/tdmpc2: multi-task, LSTM embedder, termination head, batched MPPI (eager or compiled)."""

    multitask = True

    def __init__(self, cfg: TdMpc2Config, device: torch.device, batch_size: int) -> None:
        self.name = "ours+compile" if cfg.compile else "ours"
        self.warmup = 3 if cfg.compile else 1  # compiled: the first calls compile and record CUDA graphs
        self.agent = TdMpc2Agent(cfg, OBS_DIM, ACTION_DIM, NUM_TASKS, device)
        self.policy = self.agent.policy(explore=True)
        self.sequence_length, self.replay_keys = cfg.sequence_length, tuple(self.agent.recurrent_keys)
        self.primer = self.agent.make_primer().to(device)
        self.device, self.batch_size = device, batch_size
        self.num_parameters = sum(p.numel() for p in self.agent.model.parameters() if p.requires_grad)

    def update(self, batch: TensorDict) -> None:
        self.agent.update(batch)


class TorchRLPort(_Contender):
    """torchrl 0.15's TD-MPC2 (torchrl.objectives.tdmpc2, modules.planners, models), as its trainer builds it."""

    multitask = False  # torchrl's TD-MPC2 port is single-task

    name = "torchrl"
    warmup = 1

    def __init__(self, cfg: TdMpc2Config, device: torch.device, batch_size: int) -> None:
        from torchrl.modules import TdMpc2Planner
        from torchrl.objectives import TdMpc2Loss
        from torchrl.trainers.algorithms.configs.modules import (
            _make_tdmpc2_policy_prior,
            _make_tdmpc2_q_ensemble,
            _make_tdmpc2_world_model,
        )
        from torchrl.trainers.algorithms.tdmpc2 import TdMpc2OptimizationStepper

        common = {"num_bins": cfg.num_bins, "device": device}
        # enc_layers counts the encoder's output layer (official code); torchrl's depth counts hidden layers
        world = _make_tdmpc2_world_model(
            observation_dim=OBS_DIM,
            action_dim=ACTION_DIM,
            latent_dim=cfg.latent_dim,
            encoder_dim=cfg.enc_dim,
            encoder_depth=cfg.enc_layers - 1,
            mlp_dim=cfg.mlp_dim,
            simnorm_dim=cfg.simnorm_dim,
            **common,
        )
        prior = _make_tdmpc2_policy_prior(
            latent_dim=cfg.latent_dim,
            action_dim=ACTION_DIM,
            mlp_dim=cfg.mlp_dim,
            log_std_min=cfg.log_std_min,
            log_std_max=cfg.log_std_max,
            device=device,
        )
        q_ensemble = _make_tdmpc2_q_ensemble(
            latent_dim=cfg.latent_dim,
            action_dim=ACTION_DIM,
            mlp_dim=cfg.mlp_dim,
            num_q=cfg.num_q,
            vmin=cfg.vmin,
            vmax=cfg.vmax,
            dropout=cfg.q_dropout,
            **common,
        )
        discount = cfg.resolved_discount
        self.planner = TdMpc2Planner(world, prior, q_ensemble, discount=discount, **cfg.planning)
        self.policy = self.planner  # in training mode: exploration noise, as ours explores
        self.loss = TdMpc2Loss(
            world,
            prior,
            q_ensemble,
            horizon=cfg.horizon,
            discount=discount,
            rho=cfg.rho,
            consistency_coef=cfg.consistency_coef,
            reward_coef=cfg.reward_coef,
            value_coef=cfg.value_coef,
            entropy_coef=cfg.entropy_coef,
            scale_tau=cfg.scale_tau,
        ).to(device)  # its discount and running-scale buffers
        # the optimisers torchrl's TD-MPC2 trainer builds (trainers/algorithms/configs/trainers.py)
        optimizer_model = torch.optim.Adam(
            [
                {"params": list(world.encoder.parameters()), "lr": cfg.lr * cfg.enc_lr_scale},
                {
                    "params": [
                        *world.dynamics.parameters(),
                        *world.reward_head.parameters(),
                        *q_ensemble.q_params.parameters(),
                    ],
                    "lr": cfg.lr,
                },
            ],
            lr=cfg.lr,
        )
        optimizer_actor = torch.optim.Adam(prior.parameters(), lr=cfg.lr, eps=cfg.pi_eps)
        self.stepper = TdMpc2OptimizationStepper(self.loss, optimizer_model, optimizer_actor, target_tau=cfg.tau)
        # what the stepper reads from its Trainer (clip_grad_norm=True, clip_norm=20: the trainer defaults)
        self.trainer = SimpleNamespace(
            loss_module=self.loss, clip_grad_norm=True, clip_norm=cfg.grad_clip_norm, target_net_updater=None
        )
        self.sequence_length, self.replay_keys = cfg.horizon, ()
        self.primer = self.planner.make_tensordict_primer().to(device)
        self.device, self.batch_size = device, batch_size
        modules = (world, prior, q_ensemble)
        self.num_parameters = sum(p.numel() for m in modules for p in m.parameters() if p.requires_grad)

    def update(self, batch: TensorDict) -> None:
        self.stepper.step(self.trainer, batch.to(self.device))
