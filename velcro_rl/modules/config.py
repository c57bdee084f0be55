"""Configuration dataclasses for the learning modules (one per component, Hydra-friendly)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

from velcro_rl.envs.spec import NUM_ACTIONS, TACTILE_CHANNELS

NORMS = ("layer", "batch", "none")
SYMMETRIES = ("none", "c4")


@dataclass
class QNetConfig:
    """Architecture of the (recurrent) Q-network.

    Defaults follow the paper / the authors' code (REFERENCE.md section 5): tactile LSTM, two linear
    layers to a 150-d feature ``z``; Q-trunk of two linear layers (512, 128) with normalisation and ReLU;
    an LSTM of 128 over decisions; a linear head with one value per primitive.

    Attributes:
        use_tactile: read ``"tactile"``/``"tactile_mask"`` (False for the ``no_force`` ablation).
        use_position: read ``"position"`` (False for the ``no_position`` ablation).
        use_boundary_estimate: also read ``"boundary_estimate"`` ``[9]``, the shipped tactile
            estimator's boundary (beyond the paper; the env must come from
            ``velcro_rl.baselines.boundary_input.load``).
        recurrent: LSTM over decisions (False = the reactive agent: no memory, no primer).
        tactile_lstm_hidden: hidden size of the LSTM over the samples of one macro-step (code: 234).
        tactile_hidden: width of the first linear layer after the tactile LSTM (code: 512).
        feature_dim: size of the tactile feature ``z`` (paper: 150).
        mlp_hidden: widths of the two linear layers of the Q trunk (paper/code: 512, 128).
        lstm_hidden: hidden size of the decision-level LSTM (code: 128).
        dueling: dueling head ``V + A - mean(A)`` (authors' code) instead of a plain linear head.
        norm: normalisation after each trunk layer: ``"layer"``, ``"batch"`` (flattened over all batch
            dimensions so ``[B, T, F]`` works) or ``"none"``.
        tactile_channels: columns of a tactile sample (12).
        position_dim: size of ``"position"`` (6).
        action_dim: number of discrete primitives (6).
        symmetry: ``"none"``, or ``"c4"``: the Q-values are averaged over the four quarter turns about
            the world's vertical, ``Q(o, a) = mean_k Q'(g_k o, g_k a)``, so whatever the network learns
            for one heading quadrant holds in all four (:mod:`velcro_rl.modules.symmetry`). The network
            runs on four copies (``benchmarks/symmetry_cost.py``: 2.8 x per update, 1.8 x per
            collection step); needs quarter-turn-symmetric normalisation statistics (the trainer
            makes them).
    """

    use_tactile: bool = True
    use_position: bool = True
    use_boundary_estimate: bool = False
    recurrent: bool = True
    tactile_lstm_hidden: int = 234
    tactile_hidden: int = 512
    feature_dim: int = 150
    mlp_hidden: List[int] = field(default_factory=lambda: [512, 128])
    lstm_hidden: int = 128
    dueling: bool = False
    norm: str = "layer"
    tactile_channels: int = TACTILE_CHANNELS
    position_dim: int = 6
    action_dim: int = NUM_ACTIONS
    symmetry: str = "none"

    def __post_init__(self) -> None:
        if self.symmetry not in SYMMETRIES:
            raise ValueError(f"QNetConfig.symmetry must be one of {SYMMETRIES}, got {self.symmetry!r}")
        if self.norm not in NORMS:
            raise ValueError(f"QNetConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if not (self.use_tactile or self.use_position):
            raise ValueError("QNetConfig: at least one of use_tactile / use_position must be True")
        if len(self.mlp_hidden) == 0:
            raise ValueError("QNetConfig.mlp_hidden needs at least one layer")
        if self.use_boundary_estimate and self.symmetry != "none":
            raise ValueError("QNetConfig: use_boundary_estimate with symmetry=c4 is not supported (the "
                             "estimate's vectors are not turned with the other inputs)")


SCHEDULES = ("linear", "exponential", "constant")


@dataclass
class ExplorationConfig:
    """Epsilon-greedy exploration schedule.

    Attributes:
        schedule: ``"linear"`` (per frame, from ``eps_init`` to ``eps_end`` over ``annealing_frames``),
            ``"exponential"`` (per episode, the authors' ``exp_floor + exp_scale * exp(-episode /
            exp_episodes)`` = 0.05 + 0.949 exp(-episode / 500)) or ``"constant"`` (``eps_init``).
        eps_init, eps_end, annealing_frames: linear schedule.
        exp_floor, exp_scale, exp_episodes: exponential schedule.
        action_dim: number of discrete primitives (the random action is a one-hot of this size).
        repeat_mu: 0 (default): plain epsilon-greedy, one random decision at a time. ``> 0``:
            epsilon-z-greedy, a random primitive held for ``n ~ zeta(repeat_mu)`` decisions
            (:class:`velcro_rl.modules.exploration.TemporallyExtendedEGreedy`; the paper's value is 2).
        repeat_max: the longest repetition, in decisions.
    """

    schedule: str = "exponential"
    eps_init: float = 1.0
    eps_end: float = 0.05
    annealing_frames: int = 100_000
    exp_floor: float = 0.05
    exp_scale: float = 0.949
    exp_episodes: float = 500.0
    action_dim: int = NUM_ACTIONS
    repeat_mu: float = 0.0
    repeat_max: int = 20

    def __post_init__(self) -> None:
        if self.repeat_mu < 0 or self.repeat_max < 1:
            raise ValueError("ExplorationConfig: repeat_mu must be >= 0 and repeat_max >= 1")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"ExplorationConfig.schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.annealing_frames <= 0 or self.exp_episodes <= 0:
            raise ValueError("ExplorationConfig: annealing_frames and exp_episodes must be positive")


__all__ = ["QNetConfig", "ExplorationConfig", "NORMS", "SCHEDULES", "SYMMETRIES"]
