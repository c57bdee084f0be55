"""TD-target arithmetic for macro-steps (pure tensor functions)."""

from __future__ import annotations

import torch


def macro_step_discount(gamma: float | torch.Tensor, macro_steps: torch.Tensor) -> torch.Tensor:
    """``gamma ** k`` for a macro-step of ``k`` primitives (``macro_steps`` int, any shape)."""
    gamma = torch.as_tensor(gamma, dtype=torch.float32, device=macro_steps.device)
    return gamma ** macro_steps.to(gamma.dtype)


def td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    macro_steps: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float | torch.Tensor,
) -> torch.Tensor:
    """``r + gamma**k * (1 - terminated) * V(s')``.

    Only ``terminated`` cuts bootstrapping: a truncated (time-limit) step still bootstraps from the
    value of its final observation. All inputs share one shape (e.g. ``[B, T, 1]``).
    """
    discount = macro_step_discount(gamma, macro_steps).to(reward.dtype)
    not_term = (~terminated.bool()).to(reward.dtype)
    return reward + discount * not_term * next_value
