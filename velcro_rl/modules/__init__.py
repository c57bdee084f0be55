"""TensorDict modules for velcro-rl: tactile encoder, (recurrent) Q-network, exploration.

Public API:
    QNetConfig, build_q_network, QNetwork, TactileEncoder, TactileSequenceNet,
    ExplorationConfig, build_exploration, EpsilonSchedule,
    QuarterTurnAverage (``QNetConfig(symmetry="c4")``).
"""

from velcro_rl.modules.config import ExplorationConfig, QNetConfig
from velcro_rl.modules.exploration import EpsilonSchedule, build_exploration
from velcro_rl.modules.layers import ConcatMLP, DuelingHead, FlatBatchNorm1d
from velcro_rl.modules.qnet import (
    ACTION,
    ACTION_VALUE,
    CHOSEN_ACTION_VALUE,
    RECURRENT_STATE_C,
    RECURRENT_STATE_H,
    QNetwork,
    build_q_network,
)
from velcro_rl.modules.symmetry import QuarterTurnAverage
from velcro_rl.modules.tactile import TACTILE_FEATURE, TACTILE_MASK, TactileEncoder, TactileSequenceNet

__all__ = [
    "ACTION",
    "ACTION_VALUE",
    "CHOSEN_ACTION_VALUE",
    "RECURRENT_STATE_C",
    "RECURRENT_STATE_H",
    "TACTILE_FEATURE",
    "TACTILE_MASK",
    "ConcatMLP",
    "DuelingHead",
    "EpsilonSchedule",
    "ExplorationConfig",
    "FlatBatchNorm1d",
    "QNetConfig",
    "QNetwork",
    "QuarterTurnAverage",
    "TactileEncoder",
    "TactileSequenceNet",
    "build_exploration",
    "build_q_network",
]
