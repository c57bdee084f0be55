"""Objectives for velcro-rl: double DQN on recurrent ``[B, T]`` slices with macro-step discounting.

Public API: :class:`DQNConfig`, :func:`make_loss`, :func:`make_target_updater`,
:class:`SequenceDQNLoss`, :func:`td_target`, :func:`n_step_td_target`, :func:`macro_step_discount`,
:func:`complete_target_mask`, :func:`signed_hyperbolic` and its inverse :func:`signed_parabolic`.

Typical wiring (modules -> env -> collector -> replay -> loss)::

    q = build_q_network(QNetConfig(use_tactile=True, use_position=True, recurrent=True))
    env = make_env(env_cfg, policy_primers=[q.make_primer()] if q.make_primer() else [])
    explore, eps = build_exploration(q.policy, ExplorationConfig())
    loss, target_updater = make_loss(q, DQNConfig(gamma=0.96, burn_in=0))
    optim = torch.optim.RMSprop(loss.parameters(), lr=5e-4)
    rb = make_replay_buffer(ReplayConfig(slice_len=4 + burn_in, batch_size=128))
    for data in Collector(env, explore, frames_per_batch=..., total_frames=...):
        rb.extend(data)
        eps.step(frames=data.numel(), episodes=int(data["next", "done"].sum()))
        batch = rb.sample()                      # [B, T]
        out = loss(batch)
        optim.zero_grad(); out["loss"].backward(); optim.step()
        target_updater.step()
        rb.update_priority(batch)                # no-op unless prioritized

Checkpoint ``loss.state_dict()`` (online + target parameters), ``target_updater.state_dict()`` (hard
update counter), ``eps.state_dict()`` and ``rb.dumps(dir)``.
"""

from velcro_rl.objectives.config import DQNConfig
from velcro_rl.objectives.factory import make_loss, make_target_updater
from velcro_rl.objectives.sequence_dqn import VALID, SequenceDQNLoss, observation_keys, rnn_state_keys
from velcro_rl.objectives.targets import (
    complete_target_mask,
    macro_step_discount,
    n_step_td_target,
    signed_hyperbolic,
    signed_parabolic,
    td_target,
)

__all__ = [
    "VALID",
    "DQNConfig",
    "SequenceDQNLoss",
    "complete_target_mask",
    "macro_step_discount",
    "make_loss",
    "make_target_updater",
    "n_step_td_target",
    "observation_keys",
    "rnn_state_keys",
    "signed_hyperbolic",
    "signed_parabolic",
    "td_target",
]
