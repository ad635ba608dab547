"""The TD-MPC2 world model: networks only (Hansen et al., ICLR 2024; official `common/world_model.py`).

Components, all conditioned on a learnable task embedding (`nn.Embedding`, max_norm=1) when there is
more than one task:
- an LSTM observation embedder followed by the TD-MPC2 encoder (-> SimNorm latent); the LSTM lets
  the latent summarise the tip's path so far, from which the vessel shape can be inferred
  (Robertshaw et al. 2025, "Controller architecture");
- latent dynamics (-> SimNorm), a reward head and an ensemble of Q-heads (discrete regression over
  `num_bins` symlog bins), a termination head (logit of "this transition reached the target") and a
  tanh-squashed Gaussian policy prior with per-task action masks;
- a target copy of the Q-ensemble for TD targets (soft-updated, never trained by gradient).

The planner uses `next`, `predict_reward`, `predict_termination`, `pi` and `q_value`; the loss also
uses the logits. Every method takes the task vector (`task_vector(task_index)`, None when
single-task) already broadcast to the batch of its other inputs.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call

from algos.tdmpc2.config import TdMpc2Config
from algos.tdmpc2.layers import SimNorm, mlp, zero_output_layer
from algos.tdmpc2.math import two_hot_inv

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _cat(*parts: torch.Tensor | None) -> torch.Tensor:
    return torch.cat([p for p in parts if p is not None], dim=-1)


def _take(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x[index] along dim 0, written as a gather: inductor's rewrite of randperm()[:k]-indexing
    fails on the plain form (torch 2.13)."""
    return x.gather(0, index.reshape(-1, *([1] * (x.dim() - 1))).expand(index.shape[0], *x.shape[1:]))


class WorldModel(nn.Module):
    """TD-MPC2's networks for `obs_dim` observations, `action_dim` actions and `num_tasks` tasks."""

    def __init__(self, cfg: TdMpc2Config, obs_dim: int, action_dim: int, num_tasks: int) -> None:
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim), ("num_tasks", num_tasks)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"WorldModel {name} must be an int >= 1, got {value!r}")
        self.cfg = cfg
        self.obs_dim, self.action_dim, self.num_tasks = obs_dim, action_dim, num_tasks
        task_dim = cfg.task_dim if num_tasks > 1 else 0
        self.task_dim = task_dim
        self.task_embedding = nn.Embedding(num_tasks, task_dim, max_norm=1.0) if task_dim else None
        latent, hidden, act_dim = cfg.latent_dim, cfg.mlp_dim, action_dim
        self.embedder = nn.LSTMCell(obs_dim, cfg.lstm_dim)
        # the LSTM is the encoder's first layer; the official encoder has max(enc_layers - 1, 1) hidden layers
        self.encoder = mlp(
            cfg.lstm_dim + task_dim,
            max(cfg.enc_layers - 2, 0) * [cfg.enc_dim],
            latent,
            SimNorm(cfg.simnorm_dim),
        )
        self.dynamics = mlp(latent + act_dim + task_dim, 2 * [hidden], latent, SimNorm(cfg.simnorm_dim))
        self.reward_head = mlp(latent + act_dim + task_dim, 2 * [hidden], cfg.num_bins)
        self.termination_head = mlp(latent + task_dim, 2 * [hidden], 1) if cfg.episodic else None
        self.policy_head = mlp(latent + task_dim, 2 * [hidden], 2 * act_dim)
        self.q_ensemble = mlp(
            latent + act_dim + task_dim,
            2 * [hidden],
            cfg.num_bins,
            dropout=cfg.q_dropout,
            num_members=cfg.num_q,
        )
        zero_output_layer(self.reward_head)
        zero_output_layer(self.q_ensemble)
        self.target_q_ensemble = copy.deepcopy(self.q_ensemble).requires_grad_(False).eval()
        masks = torch.ones(num_tasks, action_dim)
        if cfg.action_masks is not None:
            masks = torch.as_tensor(cfg.action_masks, dtype=torch.float32)
            if masks.shape != (num_tasks, action_dim) or not ((masks == 0) | (masks == 1)).all():
                raise ValueError(
                    f"tdmpc2.action_masks must be {num_tasks} x {action_dim} of 0/1, got {cfg.action_masks!r}"
                )
            if (masks.sum(-1) == 0).any():
                raise ValueError(
                    f"tdmpc2.action_masks: every task needs a valid action, got {cfg.action_masks!r}"
                )
        self.register_buffer("action_masks", masks)

    def train(self, mode: bool = True):
        super().train(mode)
        self.target_q_ensemble.eval()  # no dropout in TD targets
        return self

    # ------------------------------------------------------------------ task conditioning
    def task_vector(self, task_index: torch.Tensor) -> torch.Tensor | None:
        """Task embeddings [..., task_dim] for task indices [...] (None for single-task models)."""
        if self.task_embedding is None:
            return None
        return self.task_embedding(task_index)

    def action_mask(self, task_index: torch.Tensor) -> torch.Tensor:
        """Valid-action masks [..., action_dim] of 0/1 for task indices [...]."""
        return self.action_masks[task_index]

    # ------------------------------------------------------------------ observation embedding
    def initial_state(self, batch: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        zeros = torch.zeros(batch, self.cfg.lstm_dim, device=device or self.action_masks.device)
        return zeros, zeros.clone()

    def embed_step(
        self,
        observation: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor],
        is_init: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One LSTM step on observations [B, obs_dim]; the state is zeroed first where `is_init` [B]."""
        hidden, cell = state
        if is_init is not None:
            keep = (~is_init.reshape(-1, 1).bool()).to(hidden.dtype)
            hidden, cell = hidden * keep, cell * keep
        return self.embedder(observation, (hidden, cell))

    def encode(self, embedding: torch.Tensor, task_vec: torch.Tensor | None) -> torch.Tensor:
        """Latent state (SimNorm) from an LSTM output."""
        return self.encoder(_cat(embedding, task_vec))

    # ------------------------------------------------------------------ latent model
    def next(self, z: torch.Tensor, action: torch.Tensor, task_vec: torch.Tensor | None) -> torch.Tensor:
        return self.dynamics(_cat(z, action, task_vec))

    def reward_logits(
        self, z: torch.Tensor, action: torch.Tensor, task_vec: torch.Tensor | None
    ) -> torch.Tensor:
        return self.reward_head(_cat(z, action, task_vec))

    def predict_reward(
        self, z: torch.Tensor, action: torch.Tensor, task_vec: torch.Tensor | None
    ) -> torch.Tensor:
        cfg = self.cfg
        return two_hot_inv(self.reward_logits(z, action, task_vec), cfg.vmin, cfg.vmax, cfg.num_bins)

    def termination_logit(self, next_z: torch.Tensor, task_vec: torch.Tensor | None) -> torch.Tensor:
        """Logit [..., 1] that the transition into latent `next_z` was terminal (target reached)."""
        if self.termination_head is None:
            raise RuntimeError("this world model has no termination head (tdmpc2.episodic = false)")
        return self.termination_head(_cat(next_z, task_vec))

    def predict_termination(self, next_z: torch.Tensor, task_vec: torch.Tensor | None) -> torch.Tensor | None:
        """Probability [..., 1] that `next_z` is terminal, or None for non-episodic models."""
        if self.termination_head is None:
            return None
        return torch.sigmoid(self.termination_logit(next_z, task_vec))

    # ------------------------------------------------------------------ policy prior
    def pi(
        self, z: torch.Tensor, task_vec: torch.Tensor | None, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample the squashed Gaussian prior: (action, mean action, log_prob [..., 1], scaled entropy).

        Masked action dimensions are 0 and excluded from the log-probability; the entropy is scaled by
        the number of valid dimensions (TD-MPC2's multi-task convention).
        """
        cfg = self.cfg
        mean, raw_log_std = self.policy_head(_cat(z, task_vec)).chunk(2, dim=-1)
        log_std = cfg.log_std_min + 0.5 * (cfg.log_std_max - cfg.log_std_min) * (torch.tanh(raw_log_std) + 1)
        eps = torch.randn_like(mean)
        if mask is None:
            mask = torch.ones_like(mean)
        mean, log_std, eps = mean * mask, log_std * mask, eps * mask
        action = torch.tanh(mean + eps * log_std.exp())
        log_prob = (-0.5 * eps.pow(2) - log_std - _LOG_SQRT_2PI) * mask
        log_prob = log_prob - torch.log(F.relu(1 - action.pow(2)) + 1e-6) * mask
        log_prob = log_prob.sum(-1, keepdim=True)
        scaled_entropy = -log_prob * mask.sum(-1, keepdim=True)
        return action, torch.tanh(mean), log_prob, scaled_entropy

    # ------------------------------------------------------------------ Q-ensemble
    def q_logits(
        self,
        z: torch.Tensor,
        action: torch.Tensor,
        task_vec: torch.Tensor | None,
        source: str = "online",
        heads: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Logits [K, ..., num_bins] of every Q-head, or of the `heads` given (indices [K]);
        source is "online", "detached" (online weights, no gradient to them) or "target"."""
        if source not in ("online", "detached", "target"):
            raise ValueError(f"Q source must be 'online', 'detached' or 'target', got {source!r}")
        net = self.target_q_ensemble if source == "target" else self.q_ensemble
        x = _cat(z, action, task_vec)
        x = x.unsqueeze(0).expand(self.cfg.num_q if heads is None else heads.shape[0], *x.shape)
        if heads is None and source != "detached":
            return net(x)
        params = dict(net.named_parameters())  # every ensemble parameter is [num_q, ...]
        if heads is not None:
            params = {name: _take(p, heads) for name, p in params.items()}
        if source == "detached":
            params = {name: p.detach() for name, p in params.items()}
        return functional_call(net, params, (x,))

    def q_value(
        self,
        z: torch.Tensor,
        action: torch.Tensor,
        task_vec: torch.Tensor | None,
        reduction: str = "avg",
        source: str = "online",
    ) -> torch.Tensor:
        """Two random heads decoded to values [..., 1], reduced by "min" (TD targets) or "avg".

        Without active dropout only those two heads run (the planner, TD targets), which is the
        same value for 2/num_q of the work; with it every head runs, as the official code does.
        """
        cfg = self.cfg
        if source != "target" and self.q_ensemble.training and cfg.q_dropout > 0:
            logits = self.q_logits(z, action, task_vec, source)
            logits = _take(logits, torch.randperm(cfg.num_q, device=logits.device)[:2])
        else:
            pair = torch.randperm(cfg.num_q, device=z.device)[:2]
            logits = self.q_logits(z, action, task_vec, source, heads=pair)
        values = two_hot_inv(logits, cfg.vmin, cfg.vmax, cfg.num_bins)
        if reduction == "min":
            return values.min(0).values
        if reduction == "avg":
            return values.mean(0)
        raise ValueError(f"Q reduction must be 'min' or 'avg', got {reduction!r}")

    @torch.no_grad()
    def soft_update_target_q(self, tau: float) -> None:
        """target <- (1 - tau) target + tau online (Polyak averaging)."""
        online = list(self.q_ensemble.parameters())
        target = list(self.target_q_ensemble.parameters())
        torch._foreach_lerp_(target, online, tau)

    def encoder_parameters(self) -> list[nn.Parameter]:
        """Parameters trained at the reduced encoder learning rate (LSTM embedder + encoder)."""
        return [*self.embedder.parameters(), *self.encoder.parameters()]

    def model_parameters(self) -> list[nn.Parameter]:
        """Parameters trained at the full learning rate by the model loss (all but encoder and policy)."""
        modules = [
            self.dynamics,
            self.reward_head,
            self.q_ensemble,
            self.termination_head,
            self.task_embedding,
        ]
        return [p for m in modules if m is not None for p in m.parameters()]
