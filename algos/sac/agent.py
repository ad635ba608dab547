"""`SACAgent`: the recurrent soft actor-critic of stEVE (Karstensen et al. 2024) behind the `Agent` interface.

The paper's SAC baseline (Robertshaw et al. 2025, "Controller architecture"): an LSTM embedder and
MLP heads, a tanh-Gaussian policy sampled during training and its mean used for evaluation, twin Q
critics with soft-updated targets (tau), and a learned entropy coefficient (Haarnoja et al. 2018).
See `algos/sac/loss.py` for how the shared LSTM is trained and how burn-in works.

With `compile: true` the loss runs as one compiled graph, forward and backward (`algos/compiling.py`;
"reduce-overhead" replays it as CUDA graphs), as TorchRL's and LeanRL's SAC compile their update;
the optimiser step stays eager (foreach Adam). The module's state, hence the checkpoint layout,
is the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import TensorDictPrimer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from algos.agent import Agent
from algos.compiling import CompiledAgentSettings
from algos.sac.loss import RecurrentSACLoss
from algos.sac.networks import RECURRENT_KEYS, NetworkSizes, RecurrentEmbedder, make_actor, make_critic
from kernels.checks import require_valid


@dataclass(frozen=True)
class SACConfig(CompiledAgentSettings):
    """Hyper-parameters of the recurrent SAC agent (defaults: stEVE's ranges, see STEVE.md).

    The `agent:` keys of configs/algo/sac.yaml are these fields and NetworkSizes', flat.
    """

    networks: NetworkSizes = field(default_factory=NetworkSizes)
    actor_lr: float = 3e-4  # stEVE: 2.2e-4 to 3.2e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 1.0
    burn_in: int = 10  # steps that only refresh the stored LSTM state
    horizon: int = 20  # trained steps per sub-trajectory
    max_grad_norm: float | None = None
    # speed (algos/compiling.py): compile the update's loss (forward + backward) as one graph
    compile: bool = False  # worth it on CUDA; inductor needs minutes to build on CPU
    compile_mode: str = "default"  # default | reduce-overhead (CUDA graphs) | max-autotune | max-autotune-no-cudagraphs
    compile_backend: str = "inductor"  # inductor | cudagraphs | aot_eager | eager (the last two: capture only; tests)

    def __post_init__(self) -> None:
        checks = [
            ("actor_lr", self.actor_lr > 0, "> 0"),
            ("critic_lr", self.critic_lr > 0, "> 0"),
            ("alpha_lr", self.alpha_lr > 0, "> 0"),
            ("gamma", 0 < self.gamma <= 1, "in (0, 1]"),
            ("tau", 0 < self.tau <= 1, "in (0, 1]"),
            ("alpha_init", self.alpha_init > 0, "> 0"),
            ("burn_in", isinstance(self.burn_in, int) and self.burn_in >= 0, "an int >= 0"),
            ("horizon", isinstance(self.horizon, int) and self.horizon >= 1, "an int >= 1"),
            ("max_grad_norm", self.max_grad_norm is None or self.max_grad_norm > 0, "null or > 0"),
        ]
        require_valid("sac option ", checks, self)
        _ = self.compile_options  # validates compile, compile_mode and compile_backend

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SACConfig:
        """Build from a flat mapping (`agent:` of configs/algo/sac.yaml); unknown keys are errors."""
        values = dict(values)
        network_names = {f.name for f in fields(NetworkSizes)}
        known = ({f.name for f in fields(cls)} - {"networks"}) | network_names
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown sac option(s) {unknown}; valid options are {sorted(known)}")
        sizes = NetworkSizes(**{k: values.pop(k) for k in list(values) if k in network_names})
        return cls(networks=sizes, **values)


class _ModePolicy(TensorDictModuleBase):
    """Runs a policy under a fixed exploration type (random sampling or the distribution's mean)."""

    def __init__(self, module: TensorDictModuleBase, exploration: ExplorationType) -> None:
        super().__init__()
        self.module = module
        self.exploration = exploration
        self.in_keys = module.in_keys
        self.out_keys = module.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(self.exploration):
            return self.module(tensordict)


class SACAgent(Agent):
    """Recurrent SAC: `policy(explore)` for collection/evaluation, `update(batch)` for one gradient step."""

    recurrent_keys = RECURRENT_KEYS

    def __init__(self, config: SACConfig, obs_dim: int, action_dim: int, num_tasks: int) -> None:
        super().__init__()
        self.config = config
        self.embedder = RecurrentEmbedder(obs_dim, num_tasks, config.networks)
        self.actor = make_actor(self.embedder.embedding_dim, action_dim, config.networks)
        critic = make_critic(self.embedder.embedding_dim, action_dim, config.networks)
        self.loss = RecurrentSACLoss(
            self.embedder, self.actor, critic, action_dim, config.gamma, config.burn_in, config.alpha_init
        )
        self.target_updater = SoftUpdate(self.loss.sac, tau=config.tau)
        self._policy = TensorDictSequential(self.embedder.step_module, self.actor)
        sac = self.loss.sac
        self.optimizer = torch.optim.Adam(
            [
                {
                    "params": list(self.embedder.parameters()) + list(sac.qvalue_network_params.values(True, True)),
                    "lr": config.critic_lr,
                },
                {"params": list(sac.actor_network_params.values(True, True)), "lr": config.actor_lr},
                {"params": [sac.log_alpha], "lr": config.alpha_lr},
            ]
        )
        self.num_updates = 0
        _ = sac.target_entropy  # SACLoss registers this buffer on first use: make state_dict keys stable
        self._params = [p for group in self.optimizer.param_groups for p in group["params"]]
        # A compiled function, not a module: it adds nothing to state_dict. The optimiser step stays
        # eager (foreach Adam: a few fused kernels, no host sync; PyTorch graph-breaks inside step()).
        self.embedder.unrolled = config.compile
        self._loss_fn = config.compile_options.wrap(self.loss.forward)

    @property
    def sequence_length(self) -> int:
        """burn-in + horizon; the final next observation comes from the last transition's "next"."""
        return self.config.burn_in + self.config.horizon

    def make_primer(self) -> TensorDictPrimer:
        return self.embedder.lstm_module.make_tensordict_primer()

    def policy(self, explore: bool) -> TensorDictModuleBase:
        mode = ExplorationType.RANDOM if explore else ExplorationType.DETERMINISTIC
        return _ModePolicy(self._policy, mode)

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One gradient step; returns the loss terms as 0-d tensors on the agent's device (no host sync)."""
        losses = self._loss_fn(batch.to(self.device))
        total = losses["loss_qvalue"] + losses["loss_actor"] + losses["loss_alpha"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        grad_norm = torch.zeros((), device=total.device)
        if self.config.max_grad_norm is not None:
            grad_norm = torch.nn.utils.clip_grad_norm_(self._params, self.config.max_grad_norm)
        self.optimizer.step()
        self.target_updater.step()
        self.num_updates += 1
        out = {key: value.detach() for key, value in losses.items()}
        out["grad_norm"] = grad_norm.detach()
        return out

    def distribute(self, wrap) -> None:
        # In __dict__, not a submodule: the wrapper would repeat the loss's parameters in state_dict.
        self.__dict__["_loss_fn"] = self.config.compile_options.wrap(wrap(self.loss))

    def optimizer_state(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "num_updates": self.num_updates}

    def load_optimizer_state(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state["num_updates"])


def build_sac(config: dict[str, Any], *, obs_dim: int, action_dim: int, num_tasks: int, device) -> SACAgent:
    """Registry builder: `config` is the `agent:` section of configs/algo/sac.yaml."""
    return SACAgent(SACConfig.from_dict(config), obs_dim, action_dim, num_tasks).to(device)
