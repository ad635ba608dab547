"""TD-MPC2's training objective as a TorchRL `LossModule`, with termination, multi-task and an LSTM embedder.

Follows Hansen et al. (ICLR 2024, Sec. 3 and App. A) and the official `tdmpc2.py` update:
  20 * consistency + 0.1 * reward CE + 0.1 * value CE + 1 * termination BCE, each over a latent
  rollout of `horizon` steps weighted by rho^t (termination unweighted, as in the official code);
  TD target r + gamma_task * (1 - terminated) * min of two target Q-heads at the next latent with
  a policy action; the policy loss -(Q / S + entropy_coef * scaled entropy) on detached latents,
  rho^t weighted, with S the running 5th-95th percentile range of Q (floored at 1, rate `scale_tau`).

Differences from the official code, each needed here:
- Observations are embedded by an LSTM run over the sub-trajectory: `burn_in` rows warm the state up
  (starting from the state stored at collection time, zero where "is_init"), then the learning
  window of `horizon` rows follows (earlier in slices padded at the end, ("collector", "mask"), so
  short episodes count). The target latent of every transition is the embedding of its own
  ("next", "observation"), so terminal transitions are used; window transitions after a "done" or
  on padding are masked out of every term.
- Termination is combined with multi-task (task embedding on the termination head; discount per task).
- The policy sees a detached task embedding, so the policy loss trains only the policy head.
The returned terms have disjoint gradients (model vs. policy), so one backward of their sum is exact.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from algos.tdmpc2.config import TdMpc2Config
from algos.tdmpc2.math import soft_cross_entropy
from algos.tdmpc2.world_model import WorldModel

HIDDEN_KEY = "tdmpc2_lstm_hidden"
CELL_KEY = "tdmpc2_lstm_cell"


class RunningScale(nn.Module):
    """Exponential moving average of the 5th-95th percentile range of a batch, floored at 1."""

    def __init__(self, tau: float) -> None:
        super().__init__()
        self.tau = float(tau)
        self.register_buffer("value", torch.ones(()))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        low, high = torch.quantile(x.detach().reshape(-1).float(), x.new_tensor([0.05, 0.95]).float())
        self.value.lerp_((high - low).clamp_min(1.0).to(self.value.dtype), self.tau)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x / self.value


class RunningRate(nn.Module):
    """Exponential moving average of a batch's share of positive labels among its valid entries."""

    def __init__(self, tau: float, initial: float = 0.05) -> None:
        super().__init__()
        self.tau = float(tau)
        self.register_buffer("value", torch.full((), float(initial)))

    @torch.no_grad()
    def update(self, labels: torch.Tensor, valid: torch.Tensor) -> None:
        share = (labels * valid).sum() / valid.sum().clamp_min(1.0)
        self.value.lerp_(share.to(self.value.dtype), self.tau)

    def weight(self, limit: float) -> torch.Tensor:
        """(1 - rate) / rate, clamped to [1, limit]: a positive's weight that balances the classes."""
        rate = self.value.clamp_min(1e-6)
        return ((1.0 - rate) / rate).clamp(1.0, limit)


class TdMpc2Loss(LossModule):
    """Loss terms for a [B, burn_in + horizon] batch of sub-trajectories.

    Reads "observation", "task_index", "is_init" (optional), "action", ("next", "observation"),
    ("next", "reward"), ("next", "terminated"), ("next", "done") and, if present, the LSTM state
    stored at collection (`HIDDEN_KEY`, `CELL_KEY`). Writes weighted "loss_consistency",
    "loss_reward", "loss_value", "loss_termination", "loss_pi" plus unweighted diagnostics.
    """

    def __init__(
        self, world_model: WorldModel, cfg: TdMpc2Config, discounts: torch.Tensor | None = None
    ) -> None:
        super().__init__()
        self.world_model = world_model
        self.cfg = cfg
        if discounts is None:
            discounts = torch.full((world_model.num_tasks,), cfg.resolved_discount)
        discounts = torch.as_tensor(discounts, dtype=torch.float32)
        if discounts.shape != (world_model.num_tasks,) or not ((discounts >= 0) & (discounts <= 1)).all():
            raise ValueError(
                f"discounts must be {world_model.num_tasks} values in [0, 1], got {discounts.tolist()}"
            )
        self.register_buffer("discounts", discounts)
        self.register_buffer("rho_weights", cfg.rho ** torch.arange(cfg.horizon + 1, dtype=torch.float32))
        self.scale = RunningScale(cfg.scale_tau)
        # only where used, so that checkpoints of runs without it keep their state dict
        self.terminal_rate = RunningRate(cfg.scale_tau) if cfg.balance_terminals else None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """TD-MPC2 computes its own TD targets; TorchRL value estimators do not apply."""

    # ----------------------------------------------------------------------------- embedding
    def _window(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Run the LSTM over the slice and pick each sample's learning window of `horizon` rows.

        The window starts at row `burn_in`, or earlier where the slice has fewer valid rows
        (("collector", "mask"), padding at the end), so short episodes are learned from too.
        Returns the window's row indices [B, H], its embeddings [B, H, D] (with grad), the embeddings
        of each row's ("next", "observation") [B, H, D] (no grad) and the mask [B, H] of window
        transitions that are real and in the episode of the window's first row.
        """
        model, cfg = self.world_model, self.cfg
        obs = batch["observation"]
        num_samples, num_rows = obs.shape[:2]
        horizon, burn_in = cfg.horizon, cfg.burn_in
        if obs.dim() != 3 or num_rows != burn_in + horizon:
            raise ValueError(
                f"TdMpc2Loss expects [B, burn_in + horizon = {burn_in + horizon}] sub-trajectories, "
                f"got observations of shape {tuple(obs.shape)}"
            )
        device = obs.device
        row_mask = batch.get(("collector", "mask"), None)
        row_mask = (
            torch.ones(obs.shape[:2], dtype=torch.bool, device=device) if row_mask is None else row_mask
        )
        row_mask = row_mask.reshape(num_samples, num_rows).bool()
        is_init = batch.get("is_init", None)
        is_init = (
            torch.zeros_like(row_mask) if is_init is None else is_init.reshape(num_samples, num_rows).bool()
        )
        num_valid = row_mask.sum(1)
        start = (num_valid - horizon).clamp(0, burn_in)  # [B]
        if cfg.spread_episode_ends:  # a slice that ends its episode: the end at any window position
            last = (num_valid - 1).clamp(min=0)
            ends = self._gather(batch["next", "done"].reshape(num_samples, num_rows), last[:, None])[:, 0]
            latest = torch.where(ends.bool(), last, start)
            offset = (torch.rand(start.shape, device=device) * (latest - start + 1)).long()
            start = torch.minimum(start + offset.clamp(max=horizon - 1), latest)
        steps = torch.arange(horizon, device=device)
        rows = (start[:, None] + steps).clamp(max=num_rows - 1)  # [B, H]

        if HIDDEN_KEY in batch.keys():
            state = (batch[HIDDEN_KEY][:, 0], batch[CELL_KEY][:, 0])
        else:
            state = model.initial_state(num_samples, device)
        hiddens, cells = [], []
        for row in range(num_rows):
            if not cfg.burn_in_grad:  # truncate back-propagation at the window's start (R2D2 burn-in)
                before = (row < start)[:, None]
                state = tuple(torch.where(before, x.detach(), x) for x in state)
            state = model.embed_step(obs[:, row], state, is_init[:, row])
            hiddens.append(state[0])
            cells.append(state[1])
        window = self._gather(torch.stack(hiddens, 1), rows)
        with torch.no_grad():
            cell = self._gather(torch.stack(cells, 1), rows).flatten(0, 1)
            next_obs = self._gather(batch["next", "observation"], rows).flatten(0, 1)
            next_window = model.embedder(next_obs, (window.detach().flatten(0, 1), cell))[0].reshape(
                window.shape
            )

        real = self._gather(row_mask, rows) & (start[:, None] + steps < num_rows)
        done = self._gather(batch["next", "done"].reshape(num_samples, num_rows), rows).float()
        started = self._gather(is_init, rows).float()
        # transition t is in the window's episode iff no done before it and no episode start after row 0
        broken = torch.cat([torch.zeros_like(done[:, :1]), done[:, :-1] + started[:, 1:]], dim=1)
        valid = ((torch.cumsum(broken, dim=1) == 0) & real).float()
        return rows, window, next_window, valid

    @staticmethod
    def _gather(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """x [B, T, ...] at rows [B, H] -> [B, H, ...]."""
        index = rows.reshape(*rows.shape, *([1] * (x.dim() - 2))).expand(*rows.shape, *x.shape[2:])
        return x.gather(1, index)

    # ----------------------------------------------------------------------------- forward
    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        model, cfg = self.world_model, self.cfg
        horizon = cfg.horizon
        rows, window, next_window, valid = self._window(batch)
        num_samples = rows.shape[0]
        task = self._gather(batch["task_index"].reshape(num_samples, -1), rows)[:, 0].long()
        action = self._gather(batch["action"], rows)  # [B, H, A]
        reward = self._gather(batch["next", "reward"].reshape(num_samples, -1, 1), rows)
        terminated = self._gather(batch["next", "terminated"].reshape(num_samples, -1, 1), rows).float()
        task_vec = model.task_vector(task)
        per_step = lambda x: None if x is None else x.unsqueeze(1).expand(-1, horizon, -1)  # noqa: E731 [B, H, ...]
        task_steps = per_step(task_vec)
        discount = self.discounts[task].view(-1, 1, 1)

        # targets for every step at once (one Q-head pair for the whole horizon, as the official code)
        with torch.no_grad():
            next_z = model.encode(next_window, task_steps)  # [B, H, L]
            next_action = model.pi(next_z, task_steps, per_step(model.action_mask(task)))[0]
            next_q = model.q_value(next_z, next_action, task_steps, reduction="min", source="target")
            td_target = reward + discount * (1 - terminated) * next_q  # [B, H, 1]

        # the latent rollout is sequential; the heads then read all of its steps in one call each
        z = model.encode(window[:, 0], task_vec)
        zs = [z]
        for t in range(horizon):
            z = model.next(z, action[:, t], task_vec)
            zs.append(z)
        zs = torch.stack(zs, 1)  # [B, H + 1, L]
        reward_logits = model.reward_logits(zs[:, :-1], action, task_steps)
        q_logits = model.q_logits(zs[:, :-1], action, task_steps)  # [K, B, H, bins]

        steps = valid.sum(0).clamp_min(1.0)  # valid transitions per step

        def step_mean(per_transition: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
            """sum_t weight_t * (masked mean over the batch at step t) / horizon, of [B, H] values."""
            return ((per_transition * valid).sum(0) / steps * weights).sum() / horizon

        rho = self.rho_weights[:horizon]
        consistency = step_mean(F.mse_loss(zs[:, 1:], next_z, reduction="none").mean(-1), rho)
        # terminal transitions (successes) weighted up to balance the classes, where asked
        is_terminal = terminated.squeeze(-1)
        class_weight = torch.ones_like(is_terminal)
        if self.terminal_rate is not None:
            self.terminal_rate.update(is_terminal, valid)
            class_weight = 1.0 + is_terminal * (self.terminal_rate.weight(cfg.max_terminal_weight) - 1.0)
        reward_ce = soft_cross_entropy(reward_logits, reward, cfg.vmin, cfg.vmax, cfg.num_bins).squeeze(-1)
        reward_loss = step_mean(reward_ce * class_weight, rho)
        if cfg.ground_heads:  # the same heads on every window step's own encoded latent (depth 0 and 1)
            encoded = model.encode(window, task_steps)  # [B, H, L], with grad into the embedder
            grounded_ce = soft_cross_entropy(
                model.reward_logits(encoded, action, task_steps), reward, cfg.vmin, cfg.vmax, cfg.num_bins
            ).squeeze(-1)
            reward_loss = reward_loss + step_mean(grounded_ce * class_weight, torch.ones_like(rho))
        target = td_target.unsqueeze(0).expand(q_logits.shape[0], -1, -1, -1)
        value_ce = soft_cross_entropy(q_logits, target, cfg.vmin, cfg.vmax, cfg.num_bins).squeeze(-1).mean(0)
        value_loss = step_mean(value_ce, rho)
        termination = window.new_zeros(())
        if model.termination_head is not None:  # unweighted over the horizon, as the official code
            logit = model.termination_logit(zs[:, 1:], task_steps).squeeze(-1)
            bce = F.binary_cross_entropy_with_logits(logit, is_terminal, reduction="none")
            termination = step_mean(bce * class_weight, torch.ones_like(rho))
            if cfg.ground_heads:  # one dynamics step from every window step's encoded latent
                logit = model.termination_logit(model.next(encoded, action, task_steps), task_steps).squeeze(-1)
                bce = F.binary_cross_entropy_with_logits(logit, is_terminal, reduction="none")
                termination = termination + step_mean(bce * class_weight, torch.ones_like(rho))
        pi_loss, pi_info = self._policy_loss(zs.detach(), task, valid)
        return TensorDict(
            {
                "loss_consistency": cfg.consistency_coef * consistency,
                "loss_reward": cfg.reward_coef * reward_loss,
                "loss_value": cfg.value_coef * value_loss,
                "loss_termination": cfg.termination_coef * termination,
                "loss_pi": pi_loss,
                "consistency": consistency.detach(),
                "reward_ce": reward_loss.detach(),
                "value_ce": value_loss.detach(),
                "termination_bce": termination.detach(),
                "td_target_mean": td_target.mean().detach(),
                **pi_info,
            },
            batch_size=[],
        )

    def _policy_loss(self, zs: torch.Tensor, task: torch.Tensor, valid: torch.Tensor):
        """-(Q / running scale + entropy_coef * scaled entropy), rho^t weighted, on detached [B, H+1, L]."""
        model, cfg = self.world_model, self.cfg
        task_vec = model.task_vector(task)
        task_vec = None if task_vec is None else task_vec.detach().unsqueeze(1).expand(-1, zs.shape[1], -1)
        mask = model.action_mask(task).unsqueeze(1).expand(-1, zs.shape[1], -1)
        action, _, log_prob, scaled_entropy = model.pi(zs, task_vec, mask)
        q = model.q_value(zs, action, task_vec, reduction="avg", source="detached")
        self.scale.update(q[:, 0])
        latent_valid = torch.cat([torch.ones_like(valid[:, :1]), valid], dim=1)  # z_0 is always valid
        objective = (self.scale(q) + cfg.entropy_coef * scaled_entropy).squeeze(-1)  # [B, H+1]
        per_step = (objective * latent_valid).sum(0) / latent_valid.sum(0).clamp_min(1.0)
        loss = -(per_step * self.rho_weights[: zs.shape[1]]).mean()
        info = {
            "pi_scale": self.scale.value.detach().clone(),
            "pi_entropy": (-log_prob).mean().detach(),
            "pi_q_mean": q.mean().detach(),
        }
        return loss, info
