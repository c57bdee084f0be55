"""Objectives for velcro-rl: double DQN on recurrent slices with macro-step discounting.

Public API: DQNConfig, make_loss, make_target_updater, SequenceDQNLoss, td_target, macro_step_discount.
"""

from velcro_rl.objectives.config import DQNConfig
from velcro_rl.objectives.factory import make_loss, make_target_updater
from velcro_rl.objectives.sequence_dqn import VALID, SequenceDQNLoss, observation_keys, rnn_state_keys
from velcro_rl.objectives.targets import macro_step_discount, td_target

__all__ = [
    "VALID",
    "DQNConfig",
    "SequenceDQNLoss",
    "macro_step_discount",
    "make_loss",
    "make_target_updater",
    "observation_keys",
    "rnn_state_keys",
    "td_target",
]
