"""Networks of the recurrent SAC agent: task conditioning, the LSTM observation embedder, the heads.

Follows the stEVE controller (Karstensen et al. 2024, as used by Robertshaw et al. 2025, "Controller
architecture"): an LSTM layer turns the history of observations into a state embedding, and MLP
heads on top of it form a tanh-Gaussian actor and twin Q critics (Haarnoja et al. 2018). The task
index reaches every network either as a one-hot code or as a learned embedding (as TD-MPC2 does for
multi-task agents, Hansen et al. 2024), concatenated to the LSTM input and to the heads' input.

Tensordict keys (TorchRL convention: modules read and write named keys):
  "observation", "task_index" -> "task_feature" -> "embedder_input" -> LSTM -> "lstm_output"
  ("lstm_output", "task_feature") -> "embedding" -> actor ("loc", "scale", "action")
  ("embedding", "action") -> critic "state_action_value".
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, LSTMModule, ProbabilisticActor, TanhNormal

from kernels.checks import require_valid

TASK_ENCODINGS = ("onehot", "embedding")
RECURRENT_KEYS = ("recurrent_state_h", "recurrent_state_c")


@dataclass(frozen=True)
class NetworkSizes:
    """Sizes of the recurrent SAC networks (stEVE: LSTM 500-900 units x 1 layer; heads 3-4 x 400-900)."""

    lstm_hidden_size: int = 512  # stEVE: 500-900 units
    lstm_num_layers: int = 1
    head_hidden_sizes: tuple[int, ...] = (400, 400, 400)  # stEVE: 3-4 layers x 400-900
    task_encoding: str = "onehot"  # onehot | embedding (learned, task_embedding_dim)
    task_embedding_dim: int = 16

    def __post_init__(self) -> None:
        object.__setattr__(self, "head_hidden_sizes", tuple(int(s) for s in self.head_hidden_sizes))
        checks = [
            ("lstm_hidden_size", self.lstm_hidden_size >= 1, "an int >= 1"),
            ("lstm_num_layers", self.lstm_num_layers >= 1, "an int >= 1"),
            ("head_hidden_sizes", all(s >= 1 for s in self.head_hidden_sizes), "a list of ints >= 1"),
            ("task_encoding", self.task_encoding in TASK_ENCODINGS, f"one of {TASK_ENCODINGS}"),
            ("task_embedding_dim", self.task_embedding_dim >= 1, "an int >= 1"),
        ]
        require_valid("sac network option ", checks, self)


class TaskEncoder(nn.Module):
    """Task index (...,) int64 -> task features (..., dim): a one-hot code or a learned embedding."""

    def __init__(self, num_tasks: int, encoding: str, embedding_dim: int) -> None:
        super().__init__()
        if encoding not in TASK_ENCODINGS:
            raise ValueError(f"task encoding {encoding!r} is invalid; must be one of {TASK_ENCODINGS}")
        self.num_tasks = int(num_tasks)
        self.encoding = encoding
        if encoding == "embedding":
            # max_norm keeps task codes on a bounded sphere, as TD-MPC2's multi-task embedding does.
            self.embedding = nn.Embedding(num_tasks, embedding_dim, max_norm=1.0)
            self.dim = embedding_dim
        else:
            self.dim = self.num_tasks

    def forward(self, task_index: torch.Tensor) -> torch.Tensor:
        if self.encoding == "embedding":
            return self.embedding(task_index)
        # A comparison, not F.one_hot: that checks the index range on the host, a device sync per call.
        classes = torch.arange(self.num_tasks, device=task_index.device)
        return (task_index.unsqueeze(-1) == classes).float()


def _concat(*tensors: torch.Tensor) -> torch.Tensor:
    return torch.cat(tensors, dim=-1)


class RecurrentEmbedder(nn.Module):
    """Task features + LSTM over observations -> the state embedding every head reads.

    `step_module` runs one environment step (collection; reads/writes the recurrent state keys and
    honours "is_init"); `sequence` runs a [B, T] batch of sub-trajectories (training, with burn-in).
    With `unrolled` set, `sequence` runs the LSTM's equations step by step with the same weights
    (`torch.lstm_cell`), which `torch.compile` can trace and `nn.LSTM` it cannot.
    """

    def __init__(self, obs_dim: int, num_tasks: int, sizes: NetworkSizes) -> None:
        super().__init__()
        self.task_encoder = TaskEncoder(num_tasks, sizes.task_encoding, sizes.task_embedding_dim)
        self.lstm_module = LSTMModule(
            input_size=obs_dim + self.task_encoder.dim,
            hidden_size=sizes.lstm_hidden_size,
            num_layers=sizes.lstm_num_layers,
            in_keys=["embedder_input", *RECURRENT_KEYS],
            out_keys=["lstm_output", *(("next", key) for key in RECURRENT_KEYS)],
        )
        self.embedding_dim = sizes.lstm_hidden_size + self.task_encoder.dim
        self.step_module = TensorDictSequential(
            TensorDictModule(self.task_encoder, in_keys=["task_index"], out_keys=["task_feature"]),
            TensorDictModule(_concat, in_keys=["observation", "task_feature"], out_keys=["embedder_input"]),
            self.lstm_module,
            TensorDictModule(_concat, in_keys=["lstm_output", "task_feature"], out_keys=["embedding"]),
        )
        self.unrolled = False
        lstm = self.lstm
        self.num_layers, self.hidden_size = lstm.num_layers, lstm.hidden_size
        # The LSTM's own Parameter objects (not registered twice): traced code reaches them without
        # touching the nn.LSTM, which torch.compile refuses to trace.
        self._cell_weights = [
            tuple(getattr(lstm, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
            for layer in range(lstm.num_layers)
        ]

    @property
    def lstm(self) -> nn.LSTM:
        return self.lstm_module.lstm

    def sequence(
        self,
        observation: torch.Tensor,
        task_index: torch.Tensor,
        hidden: tuple[torch.Tensor, torch.Tensor],
        burn_in: int,
        grad_through_burn_in: torch.Tensor,
    ) -> torch.Tensor:
        """Embeddings (B, S, D) of observation sequences (B, S, obs_dim) from initial state `hidden`.

        `hidden` is (h, c), each (num_layers, B, H). The first `burn_in` steps only warm up the
        recurrent state: gradients do not flow back through them, except in rows where
        `grad_through_burn_in` (B,) bool is set (sequences that start at an episode's first step,
        whose zero initial state is exact, so every step may be trained).
        """
        inputs = torch.cat([observation, self.task_encoder(task_index)], dim=-1)
        task_feature = inputs[..., observation.shape[-1] :]
        if burn_in > 0:
            warm, (h, c) = self._run_lstm(inputs[:, :burn_in], hidden)
            keep = grad_through_burn_in.view(1, -1, 1)
            h, c = torch.where(keep, h, h.detach()), torch.where(keep, c, c.detach())
            rest, _ = self._run_lstm(inputs[:, burn_in:], (h, c))
            warm = torch.where(grad_through_burn_in.view(-1, 1, 1), warm, warm.detach())
            outputs = torch.cat([warm, rest], dim=1)
        else:
            outputs, _ = self._run_lstm(inputs, hidden)
        return torch.cat([outputs, task_feature], dim=-1)

    def _run_lstm(self, inputs: torch.Tensor, hidden: tuple[torch.Tensor, torch.Tensor]):
        """`self.lstm(inputs, hidden)` (batch first), or with `unrolled` the same computation cell by cell."""
        if not self.unrolled:
            return self.lstm(inputs, hidden)
        final_h, final_c = [], []
        for layer, weights in enumerate(self._cell_weights):
            h, c = hidden[0][layer], hidden[1][layer]
            steps = []
            for t in range(inputs.shape[1]):
                h, c = torch.lstm_cell(inputs[:, t], (h, c), *weights)
                steps.append(h)
            inputs = torch.stack(steps, dim=1)
            final_h.append(h)
            final_c.append(c)
        return inputs, (torch.stack(final_h), torch.stack(final_c))


def make_actor(embedding_dim: int, action_dim: int, sizes: NetworkSizes) -> ProbabilisticActor:
    """Tanh-Gaussian actor on "embedding": MLP -> (loc, scale) -> TanhNormal on [-1, 1]^A."""
    net = nn.Sequential(
        MLP(
            in_features=embedding_dim,
            out_features=2 * action_dim,
            num_cells=list(sizes.head_hidden_sizes),
            activation_class=nn.ReLU,
        ),
        NormalParamExtractor(),
    )
    spec = Bounded(-1.0, 1.0, shape=(action_dim,), dtype=torch.float32)
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["embedding"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        out_keys=["action"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=False,
    )


def make_critic(embedding_dim: int, action_dim: int, sizes: NetworkSizes) -> TensorDictModule:
    """One Q head on ("embedding", "action"); `SACLoss` makes the twin copies."""
    net = MLP(
        in_features=embedding_dim + action_dim,
        out_features=1,
        num_cells=list(sizes.head_hidden_sizes),
        activation_class=nn.ReLU,
    )
    return TensorDictModule(_QHead(net), in_keys=["embedding", "action"], out_keys=["state_action_value"])


class _QHead(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, embedding: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([embedding, action], dim=-1))
