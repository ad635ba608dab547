"""Symlog and two-hot discrete regression, as TD-MPC2 uses them (Hansen et al., ICLR 2024, Sec. 3.2).

Rewards and values are predicted as logits over `num_bins` bins spaced uniformly in symlog space on
[vmin, vmax]; targets are encoded "two-hot" (weight split between the two nearest bins) and trained
with cross-entropy. Decoding is the softmax-weighted bin centre, mapped back with symexp.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def symlog(x: torch.Tensor) -> torch.Tensor:
    """sign(x) log(1 + |x|): compresses large magnitudes, identity-like near 0."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    """The inverse of `symlog`."""
    return torch.sign(x) * torch.expm1(x.abs())


def bin_centres(vmin: float, vmax: float, num_bins: int, like: torch.Tensor) -> torch.Tensor:
    """The bins' positions in symlog space."""
    return torch.linspace(vmin, vmax, num_bins, dtype=like.dtype, device=like.device)


def two_hot(value: torch.Tensor, vmin: float, vmax: float, num_bins: int) -> torch.Tensor:
    """Encode scalars [..., 1] as two-hot vectors [..., num_bins] in symlog space (clamped to the range)."""
    position = (symlog(value).squeeze(-1).clamp(vmin, vmax) - vmin) / ((vmax - vmin) / (num_bins - 1))
    lower = position.floor().clamp(max=num_bins - 2)
    upper_weight = (position - lower).unsqueeze(-1)
    lower_index = lower.long().unsqueeze(-1)
    encoded = torch.zeros(*position.shape, num_bins, dtype=value.dtype, device=value.device)
    encoded = encoded.scatter(-1, lower_index, 1.0 - upper_weight)
    return encoded.scatter_add(-1, lower_index + 1, upper_weight)


def two_hot_inv(logits: torch.Tensor, vmin: float, vmax: float, num_bins: int) -> torch.Tensor:
    """Decode logits [..., num_bins] to scalars [..., 1]."""
    centres = bin_centres(vmin, vmax, num_bins, logits)
    return symexp((F.softmax(logits, dim=-1) * centres).sum(-1, keepdim=True))


def soft_cross_entropy(
    logits: torch.Tensor, target: torch.Tensor, vmin: float, vmax: float, num_bins: int
) -> torch.Tensor:
    """Cross-entropy [..., 1] of logits [..., num_bins] against two-hot codes of targets [..., 1]."""
    log_probs = F.log_softmax(logits, dim=-1)
    return -(two_hot(target, vmin, vmax, num_bins) * log_probs).sum(-1, keepdim=True)
