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


def n_step_td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    macro_steps: torch.Tensor,
    next_value: torch.Tensor,
    valid: torch.Tensor,
    gamma: float | torch.Tensor,
    n_step: int,
) -> torch.Tensor:
    """n-step TD targets along the rows of a ``[B, T, 1]`` slice.

    For step ``t`` with ``m = min(n_step, valid steps left in the row from t)``::

        G_t = sum_{j<m} D_j r_{t+j} + D_m V(s_{t+m}),   D_j = prod_{i<j} gamma**k_{t+i} (1 - terminated_{t+i})

    so a termination cuts every later term, and a row's last valid step (or a truncation there)
    bootstraps from its own next value, as :func:`td_target` does. ``next_value[:, t]`` is
    ``V(s_{t+1})``; ``valid`` ``[B, T]`` or ``[B, T, 1]`` bool. ``n_step=1`` equals :func:`td_target`.
    Uncorrected for off-policy actions (as in Rainbow and R2D2): it trades that bias for
    propagating a reward ``n_step`` decisions back per target-network copy instead of one.
    """
    if n_step < 1:
        raise ValueError(f"n_step must be >= 1, got {n_step}")
    valid = valid.reshape(reward.shape).bool()
    discount = macro_step_discount(gamma, macro_steps).to(reward.dtype) * (~terminated.bool()).to(reward.dtype)
    T = reward.shape[1]

    def ahead(x: torch.Tensor, j: int, fill) -> torch.Tensor:
        """``x[:, t + j]`` at position ``t`` (``fill`` past the row's end)."""
        if j == 0:
            return x
        pad = torch.full_like(x[:, :j], fill)
        return torch.cat([x[:, j:], pad], dim=1)[:, :T]

    total = torch.zeros_like(reward)
    bootstrap = torch.zeros_like(reward)
    product = torch.ones_like(reward)
    include = torch.ones_like(valid)
    for j in range(int(n_step)):
        include = include & ahead(valid, j, False)
        total = total + torch.where(include, product * ahead(reward, j, 0.0), 0.0)
        product = torch.where(include, product * ahead(discount, j, 0.0), product)
        bootstrap = torch.where(include, product * ahead(next_value, j, 0.0), bootstrap)
    return total + bootstrap


def complete_target_mask(valid: torch.Tensor, ended: torch.Tensor, n_step: int) -> torch.Tensor:
    """Positions of a ``[B, T]`` slice whose ``n_step`` target is complete.

    A target is complete when ``n_step`` valid decisions lie ahead of it inside the row, or when the
    row's valid steps end with its episode (``ended``: terminated or truncated at that step), so that
    the sum stops where the episode stops. Elsewhere the slice's end cut it short (
    :func:`n_step_td_target` then bootstraps early). With the mask as the loss's, the slice's last
    ``n_step - 1`` decisions serve only as the targets' tail (R2D2 samples sequences so, for the same
    reason). ``valid`` / ``ended``: bool ``[B, T]`` or ``[B, T, 1]``; returns bool ``[B, T]``.
    """
    valid = valid.reshape(valid.shape[0], -1).bool()
    ended = ended.reshape(valid.shape).bool() & valid
    # valid steps from t to the row's end (rows are valid then padding: a suffix count is enough)
    ahead = valid.flip(1).cumsum(1).flip(1)
    row_ends_episode = ended.any(dim=1, keepdim=True)
    return valid & ((ahead >= int(n_step)) | row_ends_episode)


def signed_hyperbolic(x: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """R2D2's value rescaling ``h(x) = sign(x)(sqrt(|x| + 1) - 1) + eps x`` (Kapturowski et al. 2019).

    It compresses returns of tens of hooks to single figures while staying invertible
    (:func:`signed_parabolic`), so a Q-network learns ``h(Q)`` and the greedy action is unchanged.
    """
    return torch.sign(x) * (torch.sqrt(x.abs() + 1.0) - 1.0) + eps * x


def signed_parabolic(x: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """The inverse of :func:`signed_hyperbolic` (Pohlen et al. 2018, Proposition A.2)."""
    z = torch.sqrt(1.0 + 4.0 * eps * (eps + 1.0 + x.abs())) - 1.0
    return torch.sign(x) * ((z / (2.0 * eps)) ** 2 - 1.0)
