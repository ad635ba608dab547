"""Every knob of our TD-MPC2 (Hansen et al., "TD-MPC2: Scalable, Robust World Models for Continuous
Control", ICLR 2024), with the official defaults, the paper's (Robertshaw et al. 2025) LSTM
observation embedder, and the model-size presets of the official code (1M/5M/19M/48M).

The `agent:` keys of `configs/algo/tdmpc2.yaml` are this dataclass's fields, with its defaults (the
Hydra schema is built from it: algos/config_schema.py); `TdMpc2Config.from_dict` builds it from that
section (or any plain dict) and rejects unknown keys by name.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from algos.compiling import CompiledAgentSettings
from kernels.checks import require_valid

#: Official TD-MPC2 presets: encoder width, MLP width, latent size, encoder layers, Q-heads.
MODEL_SIZES: dict[str, dict[str, int]] = {
    "1M": {"enc_dim": 256, "mlp_dim": 384, "latent_dim": 128, "enc_layers": 2, "num_q": 2},
    "5M": {"enc_dim": 256, "mlp_dim": 512, "latent_dim": 512, "enc_layers": 2, "num_q": 5},
    "19M": {"enc_dim": 1024, "mlp_dim": 1024, "latent_dim": 768, "enc_layers": 3, "num_q": 5},
    "48M": {"enc_dim": 1792, "mlp_dim": 1792, "latent_dim": 768, "enc_layers": 4, "num_q": 5},
}
SIZE_KEYS = ("enc_dim", "mlp_dim", "latent_dim", "enc_layers", "num_q")


@dataclass
class TdMpc2Config(CompiledAgentSettings):
    """TD-MPC2 settings. Size fields left as None take the `model_size` preset."""

    # --- model
    model_size: str = "5M"  # a MODEL_SIZES preset
    enc_dim: int | None = None
    mlp_dim: int | None = None
    latent_dim: int | None = None
    enc_layers: int | None = None
    num_q: int | None = None
    lstm_dim: int | None = None  # LSTM embedder width; None -> enc_dim
    task_dim: int = 96  # task-embedding size (used when num_tasks > 1; 0 disables)
    simnorm_dim: int = 8
    num_bins: int = 101
    vmin: float = -10.0
    vmax: float = 10.0
    q_dropout: float = 0.01
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    episodic: bool = True  # termination head, (1 - terminated) targets, masked imagined rewards
    action_masks: list[list[float]] | None = None  # [num_tasks][action_dim] of 0/1; None: all valid
    # --- losses
    horizon: int = 3
    burn_in: int = 8  # LSTM warm-up steps before the learning window
    burn_in_grad: bool = True  # back-propagate through the burn-in (truncated BPTT) or not (R2D2)
    rho: float = 0.5
    consistency_coef: float = 20.0
    reward_coef: float = 0.1
    value_coef: float = 0.1
    termination_coef: float = 1.0
    #: Weight terminal transitions (a success, here) in the reward and termination losses by
    #: (1 - r) / r, r the running share of terminal transitions in the loss windows (at most
    #: `max_terminal_weight`), so that a rare success is not averaged away: a class-balanced BCE
    #: (King & Zeng 2001's prior correction; `pos_weight` in torch) and the same for the reward head.
    balance_terminals: bool = False
    max_terminal_weight: float = 50.0
    #: Also fit the reward head on every window step's encoded latent (depth 0) and the termination
    #: head one dynamics step from it (depth 1, what the planner's first imagined step reads), besides
    #: the latent rollout's (the official code's only). A slice's episode end sits at its window's last
    #: step nearly always, so the rollout alone learns it only at the deepest, least weighted depth,
    #: and its termination head learns depth, not success (BENCHMARKS.md, "Where the success signal was lost").
    ground_heads: bool = False
    #: A slice that ends its episode puts its window so that the last transition lands at any of
    #: the H positions, uniformly, instead of always the last (deepest, least weighted) one.
    spread_episode_ends: bool = False
    entropy_coef: float = 1e-4
    scale_tau: float = 0.01
    discount: float | None = None  # None: clip((L/5 - 1) / (L/5), discount_min, discount_max), L = episode_length
    episode_length: int = 200
    discount_min: float = 0.95
    discount_max: float = 0.995
    # --- optimisation
    lr: float = 3e-4
    enc_lr_scale: float = 0.3
    pi_eps: float = 1e-5
    grad_clip_norm: float = 20.0
    tau: float = 0.01
    # --- planner (batched MPPI)
    mpc: bool = True  # False: act with the policy prior only
    iterations: int = 6
    num_samples: int = 512
    num_elites: int = 64
    num_pi_trajs: int = 24
    min_std: float = 0.05
    max_std: float = 2.0
    temperature: float = 0.5
    max_plan_envs: int = 1024  # environments planned in one batch; more are planned in groups (GPU memory)
    # --- speed (algos/compiling.py)
    compile: bool = False  # compile the update's loss and the acting step (worth it on CUDA; slow to build on CPU)
    compile_mode: str = "default"  # default | reduce-overhead (CUDA graphs) | max-autotune | max-autotune-no-cudagraphs
    compile_backend: str = "inductor"  # inductor | cudagraphs | aot_eager | eager (the last two: capture only; tests)

    def __post_init__(self) -> None:
        if self.model_size not in MODEL_SIZES:
            raise ValueError(
                f"tdmpc2.model_size = {self.model_size!r}; valid sizes are {sorted(MODEL_SIZES)}"
            )
        for key in SIZE_KEYS:
            if getattr(self, key) is None:
                setattr(self, key, MODEL_SIZES[self.model_size][key])
        if self.lstm_dim is None:
            self.lstm_dim = self.enc_dim
        checks = [
            ("enc_dim", self.enc_dim >= 1, ">= 1"),
            ("mlp_dim", self.mlp_dim >= 1, ">= 1"),
            (
                "latent_dim",
                self.latent_dim >= 1 and self.latent_dim % self.simnorm_dim == 0,
                f"a positive multiple of simnorm_dim={self.simnorm_dim}",
            ),
            ("enc_layers", self.enc_layers >= 1, ">= 1"),
            ("num_q", self.num_q >= 2, ">= 2 (two heads are sampled for targets)"),
            ("lstm_dim", self.lstm_dim >= 1, ">= 1"),
            ("task_dim", self.task_dim >= 0, ">= 0"),
            ("simnorm_dim", self.simnorm_dim >= 1, ">= 1"),
            ("num_bins", self.num_bins >= 2, ">= 2"),
            ("vmax", self.vmax > self.vmin, f"> vmin={self.vmin}"),
            ("q_dropout", 0 <= self.q_dropout < 1, "in [0, 1)"),
            ("log_std_max", self.log_std_max > self.log_std_min, f"> log_std_min={self.log_std_min}"),
            ("horizon", self.horizon >= 1, ">= 1"),
            ("burn_in", self.burn_in >= 0, ">= 0"),
            ("rho", 0 < self.rho <= 1, "in (0, 1]"),
            ("scale_tau", 0 < self.scale_tau <= 1, "in (0, 1]"),
            ("discount", self.discount is None or 0 <= self.discount <= 1, "None or in [0, 1]"),
            ("episode_length", self.episode_length >= 1, ">= 1"),
            (
                "discount_max",
                0 <= self.discount_min <= self.discount_max <= 1,
                "0 <= discount_min <= max <= 1",
            ),
            ("lr", self.lr > 0, "> 0"),
            ("enc_lr_scale", self.enc_lr_scale > 0, "> 0"),
            ("grad_clip_norm", self.grad_clip_norm > 0, "> 0"),
            ("tau", 0 <= self.tau <= 1, "in [0, 1]"),
            ("iterations", self.iterations >= 1, ">= 1"),
            ("num_samples", self.num_samples >= 1, ">= 1"),
            (
                "num_pi_trajs",
                0 <= self.num_pi_trajs < self.num_samples or self.num_pi_trajs == self.num_samples == 0,
                f"in [0, num_samples={self.num_samples})",
            ),
            (
                "num_elites",
                1 <= self.num_elites <= self.num_samples,
                f"in [1, num_samples={self.num_samples}]",
            ),
            ("max_std", 0 < self.min_std <= self.max_std, "0 < min_std <= max_std"),
            ("temperature", self.temperature > 0 and math.isfinite(self.temperature), "finite and > 0"),
            ("max_plan_envs", self.max_plan_envs >= 1, ">= 1"),
            ("balance_terminals", isinstance(self.balance_terminals, bool), "true or false"),
            ("ground_heads", isinstance(self.ground_heads, bool), "true or false"),
            ("spread_episode_ends", isinstance(self.spread_episode_ends, bool), "true or false"),
            ("max_terminal_weight", self.max_terminal_weight >= 1, ">= 1"),
        ]
        coefs = ("consistency_coef", "reward_coef", "value_coef", "termination_coef", "entropy_coef")
        checks += [(coef, getattr(self, coef) >= 0, ">= 0") for coef in coefs]
        require_valid("tdmpc2.", checks, self)
        _ = self.compile_options  # validates compile, compile_mode and compile_backend

    @property
    def sequence_length(self) -> int:
        """Rows per sub-trajectory: burn-in + horizon (row t carries obs_t and ("next", obs_t+1))."""
        return self.burn_in + self.horizon

    @property
    def resolved_discount(self) -> float:
        """The configured discount, or TD-MPC2's heuristic clip((L/5 - 1) / (L/5), min, max)."""
        if self.discount is not None:
            return float(self.discount)
        frac = self.episode_length / 5.0
        return float(min(max((frac - 1.0) / frac, self.discount_min), self.discount_max))

    @property
    def planning(self) -> dict[str, int | float]:
        """The MPPI planner's settings, under the keyword names both our planner and torchrl's take."""
        names = "horizon iterations num_samples num_elites num_pi_trajs min_std max_std temperature"
        return {name: getattr(self, name) for name in names.split()}

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values) -> TdMpc2Config:
        """Build from a plain mapping (e.g. a Hydra DictConfig converted to a dict); unknown keys raise."""
        values = dict(values)
        values.pop("name", None)  # the registry's selector, if the YAML carries one
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown tdmpc2 option(s) {unknown}; valid options are {sorted(known)}")
        return cls(**values)
