"""The (recurrent) Q-network as a TensorDict module, and its builder."""

from __future__ import annotations

from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import LSTMModule, QValueModule

from velcro_rl.envs.spec import BOUNDARY_ESTIMATE, BOUNDARY_ESTIMATE_DIM, POSITION
from velcro_rl.modules.config import QNetConfig
from velcro_rl.modules.layers import ConcatMLP, DuelingHead
from velcro_rl.modules.tactile import TACTILE_FEATURE, TactileEncoder

Q_EMBEDDING = "q_embedding"
Q_MEMORY = "q_memory"
ACTION_VALUE = "action_value"
CHOSEN_ACTION_VALUE = "chosen_action_value"
ACTION = "action"
IS_INIT = "is_init"
RECURRENT_STATE_H = "recurrent_state_h"
RECURRENT_STATE_C = "recurrent_state_c"


class QNetwork(TensorDictSequential):
    """Q-network: ``[tactile encoder] -> trunk -> [LSTM over decisions] -> head -> QValueModule``.

    In keys: ``"tactile"``, ``"tactile_mask"`` (if ``cfg.use_tactile``), ``"position"`` (if
    ``cfg.use_position``), ``"boundary_estimate"`` (if ``cfg.use_boundary_estimate``); recurrent only:
    ``"is_init"``, ``"recurrent_state_h"``, ``"recurrent_state_c"`` (``[..., 1, lstm_hidden]``, from :meth:`make_primer`).
    Out keys: ``"action_value"`` ``[..., A]``, ``"chosen_action_value"`` ``[..., 1]`` (greedy value),
    ``"action"`` one-hot ``[..., A]``; intermediates ``"tactile_feature"``, ``"q_embedding"``,
    ``"q_memory"``; recurrent only: ``("next", "recurrent_state_h"/"_c")``.

    Run it on ``[B, T]`` slices inside ``torchrl.modules.set_recurrent_mode(True)`` (every TorchRL loss
    does); outside that context the LSTM runs one step at a time (collection).
    Build it with :func:`build_q_network`.
    """

    def __init__(self, cfg: QNetConfig, *modules: TensorDictModule):
        super().__init__(*modules)
        self.cfg = cfg

    @property
    def policy(self) -> QNetwork:
        """The greedy policy to hand to collectors (the network itself; wrap it for exploration)."""
        return self

    @property
    def lstm_module(self) -> LSTMModule | None:
        """The decision-level :class:`~torchrl.modules.LSTMModule`, or ``None`` for a reactive net."""
        for m in self.modules():  # nested: the quarter-turn wrapper holds the LSTM one level down
            if isinstance(m, LSTMModule):
                return m
        return None

    @property
    def recurrent_state_keys(self) -> list:
        """Root keys of the stored LSTM state (``[]`` for a reactive network)."""
        lstm = self.lstm_module
        return [] if lstm is None else list(lstm.in_keys[1:3])

    @property
    def observation_keys(self) -> list:
        """Observation keys read by the network (without recurrent state and ``is_init``)."""
        skip = set(self.recurrent_state_keys) | {IS_INIT}
        return [k for k in self.in_keys if k not in skip]

    def make_primer(self):
        """``TensorDictPrimer`` for the LSTM state (``env.append_transform(q.make_primer())``).

        Returns ``None`` for a reactive network (no memory, nothing to prime).
        """
        lstm = self.lstm_module
        if lstm is None:
            return None
        if self.cfg.symmetry == "c4":
            from velcro_rl.modules.symmetry import quarter_turn_primer

            return quarter_turn_primer(lstm)
        return lstm.make_tensordict_primer()


def build_q_network(cfg: QNetConfig | None = None) -> QNetwork:
    """Build the Q-network described by ``cfg`` (see :class:`QNetwork` for keys).

    With ``cfg.symmetry == "c4"`` the value modules are wrapped in
    :class:`~velcro_rl.modules.symmetry.QuarterTurnAverage` (the stored LSTM state then has shape
    ``[..., 4, 1, lstm_hidden]``, one per quarter turn, and the intermediates stay inside the wrapper).
    """
    cfg = cfg or QNetConfig()
    modules = value_modules(cfg)
    if cfg.symmetry == "c4":
        from velcro_rl.modules.symmetry import QuarterTurnAverage

        modules = [QuarterTurnAverage(TensorDictSequential(*modules), recurrent=cfg.recurrent)]
    modules.append(
        QValueModule(
            action_space="one_hot",
            action_value_key=ACTION_VALUE,
            out_keys=[ACTION, ACTION_VALUE, CHOSEN_ACTION_VALUE],
        )
    )
    return QNetwork(cfg, *modules)


def value_modules(cfg: QNetConfig) -> list[TensorDictModule]:
    """The modules from the observations to ``"action_value"`` (everything but the greedy selection)."""
    modules: list[TensorDictModule] = []
    trunk_keys: list = []
    width = 0
    if cfg.use_tactile:
        modules.append(
            TactileEncoder(cfg.tactile_channels, cfg.tactile_lstm_hidden, cfg.tactile_hidden, cfg.feature_dim)
        )
        trunk_keys.append(TACTILE_FEATURE)
        width += cfg.feature_dim
    if cfg.use_position:
        trunk_keys.append(POSITION)
        width += cfg.position_dim
    if cfg.use_boundary_estimate:
        trunk_keys.append(BOUNDARY_ESTIMATE)
        width += BOUNDARY_ESTIMATE_DIM
    trunk = ConcatMLP(width, cfg.mlp_hidden, cfg.norm)
    modules.append(TensorDictModule(trunk, in_keys=trunk_keys, out_keys=[Q_EMBEDDING]))
    head_in_key, head_width = Q_EMBEDDING, trunk.out_features
    if cfg.recurrent:
        modules.append(
            LSTMModule(
                input_size=trunk.out_features,
                hidden_size=cfg.lstm_hidden,
                in_keys=[Q_EMBEDDING, RECURRENT_STATE_H, RECURRENT_STATE_C, IS_INIT],
                out_keys=[Q_MEMORY, ("next", RECURRENT_STATE_H), ("next", RECURRENT_STATE_C)],
            )
        )
        head_in_key, head_width = Q_MEMORY, cfg.lstm_hidden
    head: nn.Module = (
        DuelingHead(head_width, cfg.action_dim) if cfg.dueling else nn.Linear(head_width, cfg.action_dim)
    )
    modules.append(TensorDictModule(head, in_keys=[head_in_key], out_keys=[ACTION_VALUE]))
    return modules
