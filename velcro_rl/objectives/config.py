"""Configuration of the DQN-family objective."""

from __future__ import annotations

from dataclasses import dataclass

TARGET_UPDATES = ("hard", "soft")
LOSSES = ("huber", "l2")


@dataclass
class DQNConfig:
    """Double-DQN objective on ``[B, T]`` slices.

    Attributes:
        gamma: discount per primitive; a macro-step of ``k`` primitives is discounted by ``gamma ** k``.
        double_dqn: pick the next action with the online network, evaluate it with the target network
            (van Hasselt et al.); ``False`` = max over the target network.
        target_update: ``"hard"`` (copy every ``hard_period`` updater steps) or ``"soft"`` (Polyak with
            ``soft_tau`` each step).
        hard_period: optimiser steps between hard target copies.
        soft_tau: Polyak factor, ``target <- (1 - tau) target + tau online``.
        burn_in: first steps of each slice that starts mid-episode only warm up the recurrent state
            (no gradient, no loss; R2D2). Slices starting an episode use every step. Ignored for a
            reactive network. Sample ``slice_len`` = learning steps + ``burn_in``.
        clipped_double_q: the authors' variant, two independently initialised online networks (each with
            its own target) trained on the same target ``r + gamma^k min_i Q_i'(s', a_i*)``.
        loss: ``"l2"`` (squared error, the default) or ``"huber"`` (smooth L1 with threshold 1). L2
            fits the mean of the TD targets, the expected return. With rewards of several hooks per
            decision the TD errors are tens, so Huber works in its unit-slope tails: its fit is a
            median, and a median ignores the minority of targets where the hold is lost. Measured on
            case 2 (``studies/touch/value_calibration.py``): Huber's Q-values came out at 2.1 x the
            returns that followed, the value of an episode that never ends; L2's at 1.18 x (full
            agent), and the full agent peeled 51 % instead of 43 % (docs/touch_experiments.md).
        n_step: decisions of one sampled slice summed before bootstrapping (1 = one-step TD). A
            1-step target moves a reward back one decision per target copy: with ``hard_period`` 250
            and ~10k updates an hour, ~40 decisions, short of an 80-decision peel.
        complete_targets: train only positions whose ``n_step`` target is complete (``n_step``
            decisions ahead inside the slice, or the episode's end): the slice's last ``n_step - 1``
            decisions only complete the targets (the default cuts them short there: with slices of 4
            and ``n_step`` 4 the mean target spans 2.5 decisions). Sample longer slices with it
            (``replay.slice_len`` >= ``burn_in + n_step``; e.g. 16 + 3 tail).
        value_rescale: fit ``h(Q)`` with R2D2's invertible ``h(x) = sign(x)(sqrt(|x|+1)-1) + 1e-3 x``
            instead of ``Q`` (returns of ~70 hooks become ~7.5), so TD errors and gradients shrink by
            about ten and a gradient clip can be rarely active instead of clipping every update.
        aux_boundary_weight: weight of an auxiliary loss that regresses the true peeling boundary
            (normal, direction, point: privileged, seen only in training) from the decision LSTM's
            output (``velcro_rl.objectives.boundary_aux``). 0 = off (the paper). The trainer then makes
            its training env with ``privileged=True``; the policy's inputs do not change.
    """

    gamma: float = 0.96
    double_dqn: bool = True
    target_update: str = "hard"
    hard_period: int = 1000
    soft_tau: float = 0.005
    burn_in: int = 0
    clipped_double_q: bool = False
    loss: str = "l2"
    n_step: int = 1
    complete_targets: bool = False
    value_rescale: bool = False
    aux_boundary_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.target_update not in TARGET_UPDATES:
            raise ValueError(f"DQNConfig.target_update must be one of {TARGET_UPDATES}, got {self.target_update!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"DQNConfig.loss must be one of {LOSSES}, got {self.loss!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError("DQNConfig.gamma must be in (0, 1]")
        if not 0.0 < self.soft_tau <= 1.0:
            raise ValueError("DQNConfig.soft_tau must be in (0, 1]")
        if not isinstance(self.n_step, int) or isinstance(self.n_step, bool) or self.n_step < 1:
            raise ValueError(f"DQNConfig.n_step must be a positive integer, got {self.n_step!r}")
        if not self.aux_boundary_weight >= 0.0:
            raise ValueError(f"DQNConfig.aux_boundary_weight must be >= 0, got {self.aux_boundary_weight!r}")
        if self.hard_period < 1 or self.burn_in < 0:
            raise ValueError("DQNConfig: hard_period must be >= 1 and burn_in >= 0")
