"""TD-MPC2 as an `algos.agent.Agent`: acting (batched MPPI or the policy prior) and updating.

Hansen et al., "TD-MPC2: Scalable, Robust World Models for Continuous Control" (ICLR 2024), with the
paper's LSTM observation embedder (Robertshaw et al. 2025). The agent owns the world model, the loss
(`algos.tdmpc2.loss`), the planner (`algos.tdmpc2.planner`) and two Adam optimisers: one for the
model (encoder at `enc_lr_scale` x lr) and one for the policy prior (eps 1e-5), as the official code.

Recurrent state carried by the collector, per environment (zeroed by the primer on reset, and
ignored where "is_init" is set): the LSTM hidden and cell state, and the planner's mean over the
horizon for the warm start.

With `compile: true` (`algos/compiling.py`) the loss (forward and backward), the acting step's
LSTM step and encoder, and the planner (one graph per group of at most `max_plan_envs`
environments, shared by every E that fills whole groups) run compiled, as the official code
compiles its update and planner; "reduce-overhead" replays them as CUDA graphs. The
optimisers stay eager (fused Adam). Nothing in the update waits on the GPU: it returns its
scalars as device tensors, fetched by the training loop when it logs.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer

from algos.agent import Agent
from algos.tdmpc2.config import TdMpc2Config
from algos.tdmpc2.loss import CELL_KEY, HIDDEN_KEY, TdMpc2Loss
from algos.tdmpc2.planner import MPPIPlanner
from algos.tdmpc2.world_model import WorldModel

PLAN_MEAN_KEY = "tdmpc2_plan_mean"
MODEL_LOSS_KEYS = ("loss_consistency", "loss_reward", "loss_value", "loss_termination")


class TdMpc2Agent(Agent):
    """TD-MPC2 for `obs_dim` observations, `action_dim` actions in [-1, 1] and `num_tasks` tasks."""

    recurrent_keys = (HIDDEN_KEY, CELL_KEY, PLAN_MEAN_KEY)

    def __init__(
        self,
        cfg: TdMpc2Config,
        obs_dim: int,
        action_dim: int,
        num_tasks: int,
        device: str | torch.device = "cpu",
        discounts: list[float] | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.model = WorldModel(cfg, obs_dim, action_dim, num_tasks)
        self.loss_module = TdMpc2Loss(self.model, cfg, None if discounts is None else torch.tensor(discounts))
        # What update and act call (compiled or not); in __dict__, not submodules: nothing added to state_dict.
        self.__dict__["_loss_fn"] = cfg.compile_options.wrap(self.loss_module.forward)  # distribute() wraps it
        self.__dict__["_embed_fn"] = cfg.compile_options.wrap(self._embed)
        self.__dict__["_prior_fn"] = cfg.compile_options.wrap(self._prior_action)
        self.planner = MPPIPlanner(
            self.model,
            action_dim,
            **cfg.planning,
            max_envs=cfg.max_plan_envs,
            compile_options=cfg.compile_options,
        )
        self.to(device)
        self.model_optimizer = torch.optim.Adam(
            [
                {"params": self.model.encoder_parameters(), "lr": cfg.lr * cfg.enc_lr_scale},
                {"params": self.model.model_parameters(), "lr": cfg.lr},
            ],
            lr=cfg.lr,
            fused=True,  # one kernel over all parameters instead of a per-tensor loop (BENCHMARKS.md)
        )
        self.pi_optimizer = torch.optim.Adam(
            self.model.policy_head.parameters(), lr=cfg.lr, eps=cfg.pi_eps, fused=True
        )
        self._model_params = [p for group in self.model_optimizer.param_groups for p in group["params"]]
        self.update_count = 0

    # ----------------------------------------------------------------------------- interface
    @property
    def sequence_length(self) -> int:
        return self.cfg.sequence_length

    def make_primer(self) -> TensorDictPrimer:
        cfg = self.cfg
        return TensorDictPrimer(
            {
                HIDDEN_KEY: Unbounded(shape=(cfg.lstm_dim,)),
                CELL_KEY: Unbounded(shape=(cfg.lstm_dim,)),
                PLAN_MEAN_KEY: Unbounded(shape=(cfg.horizon, self.model.action_dim)),
            },
            expand_specs=True,
        )

    def policy(self, explore: bool) -> TensorDictModuleBase:
        return TdMpc2Policy(self, explore)

    @torch.no_grad()
    def act(
        self,
        observation: torch.Tensor,
        task_index: torch.Tensor,
        is_init: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor],
        plan_mean: torch.Tensor,
        explore: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor], torch.Tensor]:
        """Actions [E, A] for observations [E, obs_dim]; returns (action, next LSTM state, next plan mean)."""
        model = self.model
        was_training = model.training
        model.eval()  # no dropout while acting
        try:
            hidden, cell, z, task_vec, mask, discount = self._embed_fn(observation, task_index, is_init, *state)
            if self.cfg.mpc:
                action, plan_mean = self.planner(z, task_vec, mask, discount, plan_mean, is_init, bool(explore))
            else:
                action = self._prior_fn(z, task_vec, mask, bool(explore))
        finally:
            model.train(was_training)
        return action, (hidden, cell), plan_mean

    def _embed(self, observation, task_index, is_init, hidden, cell):
        """One LSTM step and the latent, with each environment's task vector, action mask and discount."""
        model = self.model
        hidden, cell = model.embed_step(observation, (hidden, cell), is_init)
        task_vec = model.task_vector(task_index)
        z = model.encode(hidden, task_vec)
        discount = self.loss_module.discounts[task_index].unsqueeze(-1)
        return hidden, cell, z, task_vec, model.action_mask(task_index), discount

    def _prior_action(self, z, task_vec, mask, explore: bool):
        sample, mean_action = self.model.pi(z, task_vec, mask)[:2]
        return sample if explore else mean_action

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One model + policy step on a [B, burn_in + horizon] batch, then the target-Q soft update.

        Returns the loss terms and gradient norms as 0-d tensors on the agent's device (no host sync).
        """
        cfg = self.cfg
        self.model.train()
        losses = self._loss_fn(batch.to(self.device))
        model_loss = sum(losses[key] for key in MODEL_LOSS_KEYS)
        self.model_optimizer.zero_grad(set_to_none=True)
        self.pi_optimizer.zero_grad(set_to_none=True)
        (model_loss + losses["loss_pi"]).backward()  # disjoint gradients: see algos/tdmpc2/loss.py
        grad_norm = nn.utils.clip_grad_norm_(self._model_params, cfg.grad_clip_norm)
        pi_grad_norm = nn.utils.clip_grad_norm_(self.model.policy_head.parameters(), cfg.grad_clip_norm)
        self.model_optimizer.step()
        self.pi_optimizer.step()
        self.model.soft_update_target_q(cfg.tau)
        self.update_count += 1
        out = {key: value.detach() for key, value in losses.items()}
        out.update(loss_model=model_loss.detach(), grad_norm=grad_norm.detach(), pi_grad_norm=pi_grad_norm.detach())
        return out

    def distribute(self, wrap) -> None:
        # In __dict__, not a submodule: the wrapper would repeat the loss's parameters in state_dict.
        self.__dict__["_loss_fn"] = self.cfg.compile_options.wrap(wrap(self.loss_module))

    def optimizer_state(self) -> dict:
        return {
            "model_optimizer": self.model_optimizer.state_dict(),
            "pi_optimizer": self.pi_optimizer.state_dict(),
            "update_count": self.update_count,
        }

    def load_optimizer_state(self, state: dict) -> None:
        self.model_optimizer.load_state_dict(state["model_optimizer"])
        self.pi_optimizer.load_state_dict(state["pi_optimizer"])
        self.update_count = int(state["update_count"])


class TdMpc2Policy(TensorDictModuleBase):
    """The acting module: reads observations + recurrent state, writes "action" and ("next", state)."""

    def __init__(self, agent: TdMpc2Agent, explore: bool) -> None:
        super().__init__()
        self.agent = agent
        self.explore = bool(explore)
        self.in_keys = ["observation", "task_index", "is_init", HIDDEN_KEY, CELL_KEY, PLAN_MEAN_KEY]
        self.out_keys = ["action", ("next", HIDDEN_KEY), ("next", CELL_KEY), ("next", PLAN_MEAN_KEY)]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        agent, cfg = self.agent, self.agent.cfg
        observation = tensordict["observation"]
        num_envs, device = observation.shape[0], observation.device
        if observation.dim() != 2:
            raise ValueError(
                f"TdMpc2Policy expects observations [E, obs_dim], got shape {tuple(observation.shape)}"
            )
        zeros_init = torch.zeros(num_envs, dtype=torch.bool, device=device)
        is_init = tensordict.get("is_init", zeros_init).reshape(num_envs).bool()
        task_index = tensordict.get("task_index", torch.zeros(num_envs, dtype=torch.long, device=device))
        hidden, cell = agent.model.initial_state(num_envs, device)
        hidden, cell = tensordict.get(HIDDEN_KEY, hidden), tensordict.get(CELL_KEY, cell)
        plan_mean = tensordict.get(
            PLAN_MEAN_KEY, torch.zeros(num_envs, cfg.horizon, agent.model.action_dim, device=device)
        )
        action, (hidden, cell), plan_mean = agent.act(
            observation, task_index.reshape(num_envs).long(), is_init, (hidden, cell), plan_mean, self.explore
        )
        tensordict.set("action", action)
        tensordict.set(("next", HIDDEN_KEY), hidden)
        tensordict.set(("next", CELL_KEY), cell)
        tensordict.set(("next", PLAN_MEAN_KEY), plan_mean)
        return tensordict


def build_tdmpc2_agent(cfg, *, obs_dim: int, action_dim: int, num_tasks: int, device="cpu") -> TdMpc2Agent:
    """Registry builder: `cfg` is the `agent:` section of configs/algo/tdmpc2.yaml (dict, DictConfig or
    `TdMpc2Config`)."""
    if not isinstance(cfg, TdMpc2Config):
        if hasattr(cfg, "_metadata"):  # an omegaconf container
            from omegaconf import OmegaConf

            cfg = OmegaConf.to_container(cfg, resolve=True)
        cfg = TdMpc2Config.from_dict(cfg)
    return TdMpc2Agent(cfg, obs_dim, action_dim, num_tasks, device)
