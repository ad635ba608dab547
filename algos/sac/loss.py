"""Soft actor-critic loss over recurrent sub-trajectories.

SAC: Haarnoja et al. 2018; sequence replay with stored state and burn-in: R2D2, Kapturowski et al. 2019.

TorchRL's `SACLoss` computes the per-transition terms (twin-Q TD loss with target critics, actor
loss, learned entropy coefficient with target entropy -|A|); this module feeds it embeddings that a
shared LSTM computes over [B, T] sub-trajectories sampled by `SliceSampler`.

How the shared LSTM is trained (stEVE trains it through Q1's loss only, which leaves Q2 and the
actor reading features tuned for Q1): here the LSTM and task embedding are trained by the critic
loss of BOTH Q heads, and the actor reads a detached embedding. The actor loss maximises Q over
actions; letting it also move the embedding would push the features towards states the critic
overrates instead of towards predicting value, so the actor is kept off the embedder (as in
DrQ / SAC-AE, Yarats et al. 2021, where the encoder is trained by the critic only). One LSTM
serves both, so collection carries a single recurrent state.

Sequences: each sampled row holds T transitions of one episode (shorter episodes are padded by
the sampler and masked). The LSTM runs over T + 1 observations (the T root observations and the
last transition's next observation), so the next-state embedding of every transition is exact,
including terminal and truncated ones. The first `burn_in` steps start from the state stored at
collection time and only refresh it (no gradient, no loss), unless the row starts at an episode's
first step, where the zero state is exact and every step is trained.

Which transitions are trained is a mask ("learn_mask") over the whole [B, T] batch, applied by
`SACLoss`'s masked reduction, rather than a boolean selection: the shapes stay fixed and nothing
waits on the GPU, so the update can run under `torch.compile` or as a CUDA graph.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded
from torchrl.objectives import LossModule, SACLoss, ValueEstimators

from algos.sac.networks import RECURRENT_KEYS, RecurrentEmbedder

MASK_KEY = ("collector", "mask")
LEARN_KEY = "learn_mask"  # [B, T] bool: transitions that enter the losses


class RecurrentSACLoss(LossModule):
    """`SACLoss` on LSTM embeddings of [B, T] sub-trajectories: "loss_qvalue", "loss_actor", "loss_alpha"."""

    def __init__(
        self,
        embedder: RecurrentEmbedder,
        actor,
        critic,
        action_dim: int,
        gamma: float,
        burn_in: int,
        alpha_init: float = 1.0,
    ) -> None:
        super().__init__()
        self.embedder = embedder
        self.burn_in = int(burn_in)
        self.sac = SACLoss(
            actor_network=actor,
            qvalue_network=critic,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=alpha_init,
            action_spec=Bounded(-1.0, 1.0, shape=(action_dim,)),
            target_entropy=-float(action_dim),
            delay_qvalue=True,
        )
        self.sac.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        self.sac.loss_mask_key = LEARN_KEY

    def transitions(self, batch: TensorDictBase) -> TensorDictBase:
        """[B, T] transitions with "embedding" (with gradient), ("next", "embedding") (detached) and
        `LEARN_KEY`, the mask of the transitions the losses are computed on."""
        rows, steps = batch.shape
        obs, next_obs = batch["observation"], batch["next", "observation"]
        valid = batch.get(MASK_KEY, None)
        if valid is None:
            valid = torch.ones(rows, steps, dtype=torch.bool, device=obs.device)
        valid = valid.reshape(rows, steps)
        # T + 1 observations: where a row is padded, its next real observation follows its last one.
        following = torch.where(valid[:, 1:, None], obs[:, 1:], next_obs[:, :-1])
        sequence = torch.cat([obs[:, :1], following, next_obs[:, -1:]], dim=1)
        task = batch["task_index"]
        task = torch.cat([task, task[:, -1:]], dim=1)
        starts_episode = batch["is_init"][:, 0].reshape(rows)
        hidden = self._initial_state(batch, starts_episode)
        embedding = self.embedder.sequence(sequence, task, hidden, min(self.burn_in, steps), starts_episode)
        position = torch.arange(steps, device=obs.device)
        learn = valid & ((position >= self.burn_in)[None, :] | starts_episode[:, None])
        nxt = batch["next"]
        return TensorDict(
            {
                "embedding": embedding[:, :-1],
                "action": batch["action"],
                LEARN_KEY: learn,
                "next": {
                    "embedding": embedding[:, 1:].detach(),
                    "reward": nxt["reward"],
                    "done": nxt["done"],
                    "terminated": nxt["terminated"],
                },
            },
            batch_size=[rows, steps],
        )

    def _initial_state(self, batch: TensorDictBase, starts_episode: torch.Tensor):
        embedder = self.embedder
        rows = batch.shape[0]
        if all(key in batch.keys() for key in RECURRENT_KEYS):
            h, c = (batch[key][:, 0].transpose(0, 1).contiguous() for key in RECURRENT_KEYS)
            keep = (~starts_episode).view(1, rows, 1)
            return h * keep, c * keep
        zeros = torch.zeros(embedder.num_layers, rows, embedder.hidden_size, device=batch["observation"].device)
        return zeros, zeros.clone()

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        steps = batch.shape[1]
        if not self.burn_in < steps:
            raise ValueError(
                f"sub-trajectories of {steps} steps leave nothing to train after burn_in = {self.burn_in}; "
                "use a shorter burn_in or longer sequences"
            )
        data = self.transitions(batch)
        learn = data[LEARN_KEY]
        count = learn.sum()
        loss_qvalue, _ = self.sac.qvalue_v2_loss(data)
        actor_input = data.clone(False)
        actor_input.set("embedding", data["embedding"].detach())
        loss_actor, actor_meta = self.sac.actor_loss(actor_input)
        log_prob = actor_meta["log_prob"]
        mean = lambda x: torch.where(learn, x, torch.zeros_like(x)).sum() / count.clamp_min(1)  # noqa: E731
        return TensorDict(
            {
                "loss_qvalue": loss_qvalue,
                "loss_actor": loss_actor,
                "loss_alpha": mean(self.sac.alpha_loss(log_prob)),
                "alpha": self.sac._alpha,
                "entropy": -mean(log_prob),
                "transitions": count.to(log_prob.dtype),
            },
            batch_size=[],
        )
