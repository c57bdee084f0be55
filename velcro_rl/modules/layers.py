"""Small ``nn.Module`` building blocks shared by the Q-network (plain tensors in, tensors out)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class FlatBatchNorm1d(nn.BatchNorm1d):
    """``BatchNorm1d`` over the last dimension of a tensor with any number of batch dimensions.

    ``nn.BatchNorm1d`` takes dimension 1 as channels, so on ``[B, T, F]`` recurrent-mode data it would
    normalise over time (TORCHRL_NOTES). This flattens all leading dimensions to ``[N, F]`` first.
    In training mode a batch of a single element (one unbatched collection step) cannot give batch
    statistics, so the running statistics are used for it instead of raising.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        lead = x.shape[:-1]
        flat = x.reshape(-1, x.shape[-1])
        if self.training and flat.shape[0] <= 1:
            out = F.batch_norm(
                flat, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps
            )
        else:
            out = super().forward(flat)
        return out.reshape(*lead, x.shape[-1])


def make_norm(kind: str, features: int) -> nn.Module:
    """Return the normalisation layer named ``kind`` (``"layer"``, ``"batch"`` or ``"none"``)."""
    if kind == "layer":
        return nn.LayerNorm(features)
    if kind == "batch":
        return FlatBatchNorm1d(features)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r}")


class ConcatMLP(nn.Module):
    """Concatenate the inputs on the last dimension, then ``Linear -> norm -> ReLU`` per hidden size.

    Args:
        in_features: total size of the concatenated input.
        hidden: output width of each layer.
        norm: see :func:`make_norm`.
    """

    def __init__(self, in_features: int, hidden: Sequence[int], norm: str = "layer"):
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for h in hidden:
            layers += [nn.Linear(width, h), make_norm(norm, h), nn.ReLU()]
            width = h
        self.net = nn.Sequential(*layers)
        self.out_features = width

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:  # noqa: D102
        x = inputs[0] if len(inputs) == 1 else torch.cat(inputs, dim=-1)
        return self.net(x)


class DuelingHead(nn.Module):
    """Dueling Q head: ``Q = V + A - mean_a(A)`` (Wang et al. 2016; the authors' code uses it)."""

    def __init__(self, in_features: int, num_actions: int):
        super().__init__()
        self.value = nn.Linear(in_features, 1)
        self.advantage = nn.Linear(in_features, num_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        adv = self.advantage(x)
        return self.value(x) + adv - adv.mean(dim=-1, keepdim=True)


def reset_parameters(module: nn.Module) -> None:
    """Re-initialise every submodule of ``module`` that offers ``reset_parameters``."""
    for sub in module.modules():
        if sub is not module and hasattr(sub, "reset_parameters"):
            sub.reset_parameters()
