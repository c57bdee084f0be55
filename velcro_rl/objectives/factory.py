"""Build the loss module and its target-network updater from a :class:`DQNConfig`."""

from __future__ import annotations

from tensordict.nn import TensorDictModule
from torchrl.objectives import HardUpdate, SoftUpdate
from torchrl.objectives.utils import TargetNetUpdater

from velcro_rl.objectives.boundary_aux import BoundaryAuxiliary
from velcro_rl.objectives.config import DQNConfig
from velcro_rl.objectives.sequence_dqn import SequenceDQNLoss


def make_target_updater(loss_module: SequenceDQNLoss, cfg: DQNConfig) -> TargetNetUpdater:
    """``HardUpdate`` (every ``cfg.hard_period`` steps) or ``SoftUpdate`` (``tau = cfg.soft_tau``).

    Call ``updater.step()`` once after every optimiser step. ``updater.state_dict()`` holds the
    hard-update counter (checkpoint it).
    """
    if cfg.target_update == "hard":
        # torchrl's HardUpdate copies when its counter (0, 1, ..., interval) reaches ``interval``, i.e.
        # every ``interval + 1`` steps; ``hard_period - 1`` makes it copy exactly every hard_period steps.
        return HardUpdate(loss_module, value_network_update_interval=cfg.hard_period - 1)
    return SoftUpdate(loss_module, tau=cfg.soft_tau)


def make_loss(qnet: TensorDictModule, cfg: DQNConfig | None = None, expert_margin: float = 1.0,
              expert_weight: float = 1.0) -> tuple[SequenceDQNLoss, TargetNetUpdater]:
    """``(loss_module, target_updater)`` for a Q-network (e.g. from ``build_q_network``).

    Optimise ``loss_module.parameters()`` (it holds the online network's parameters, shared with
    ``qnet`` so the collector's policy follows training, plus the second network for
    ``clipped_double_q``); target parameters are buffers, changed only by ``target_updater.step()``.
    Feed the loss ``[B, T]`` slices (``SequenceReplay.sample()``). ``expert_margin`` /
    ``expert_weight``: the large-margin loss on demonstration rows (``velcro_rl.training.demonstrations``).
    """
    cfg = cfg or DQNConfig()
    auxiliary, feature_key = None, "q_memory"
    if cfg.aux_boundary_weight > 0:
        auxiliary, feature_key = _boundary_auxiliary(qnet, cfg.aux_boundary_weight)
    loss = SequenceDQNLoss(
        qnet,
        gamma=cfg.gamma,
        double_dqn=cfg.double_dqn,
        burn_in=cfg.burn_in,
        clipped_double_q=cfg.clipped_double_q,
        loss_function=cfg.loss,
        n_step=cfg.n_step,
        complete_targets=cfg.complete_targets,
        value_rescale=cfg.value_rescale,
        auxiliary=auxiliary,
        feature_key=feature_key,
        expert_margin=expert_margin,
        expert_weight=expert_weight,
    )
    return loss, make_target_updater(loss, cfg)


def _boundary_auxiliary(qnet: TensorDictModule, weight: float) -> tuple[BoundaryAuxiliary, str]:
    """The boundary head for a ``velcro_rl.modules.QNetwork``: on its decision LSTM, or its trunk if reactive."""
    from velcro_rl.modules.qnet import Q_EMBEDDING, Q_MEMORY

    qcfg = getattr(qnet, "cfg", None)
    if qcfg is None:
        raise TypeError("loss.aux_boundary_weight > 0 needs a velcro_rl QNetwork (build_q_network)")
    if qcfg.symmetry != "none":
        raise ValueError(
            "loss.aux_boundary_weight > 0 reads the network's memory, which agent.qnet.symmetry="
            f"{qcfg.symmetry} keeps inside its four turned copies: use one or the other"
        )
    if qcfg.recurrent:
        return BoundaryAuxiliary(qcfg.lstm_hidden, weight), Q_MEMORY
    return BoundaryAuxiliary(qcfg.mlp_hidden[-1], weight), Q_EMBEDDING
