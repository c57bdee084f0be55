"""Double DQN over ``[B, T]`` slices of recurrent trajectories (stored state, burn-in, gamma^k)."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import GRUModule, LSTMModule
from torchrl.objectives import LossModule

from velcro_rl.modules.layers import reset_parameters
from velcro_rl.objectives.targets import (
    complete_target_mask,
    n_step_td_target,
    signed_hyperbolic,
    signed_parabolic,
)

VALID = "valid"
"""Replay key: bool ``[B, T, 1]``, False on padding steps (see ``velcro_rl.training.replay``)."""
EXPERT = "expert"
"""Demonstration rows' key: bool ``[B, T, 1]``, True on a demonstrator's decision (``velcro_rl.training.demonstrations``)."""


def rnn_state_keys(net: nn.Module) -> list[tuple]:
    """``[(root_key, next_key), ...]`` for every recurrent state of the LSTM/GRU modules in ``net``."""
    pairs = []
    for m in net.modules():
        if isinstance(m, LSTMModule):
            pairs += [(m.in_keys[1], m.out_keys[1]), (m.in_keys[2], m.out_keys[2])]
        elif isinstance(m, GRUModule):
            pairs += [(m.in_keys[1], m.out_keys[1])]
    return pairs


def observation_keys(net: TensorDictModule) -> list:
    """In-keys of ``net`` that are observations (not recurrent states, not ``is_init``)."""
    skip = {k for k, _ in rnn_state_keys(net)} | {"is_init"}
    return [k for k in net.in_keys if k not in skip]


class SequenceDQNLoss(LossModule):
    """(Double) DQN loss on ``[B, T]`` slices, correct for recurrent Q-networks.

    Why not ``torchrl.objectives.DQNLoss``: with an LSTM it overwrites ``("next", recurrent_state_*)``
    and runs the double-DQN argmax and target passes from zero states (TORCHRL_NOTES), and its
    discount is one gamma per decision. Here:

    * the online and the target network both run in recurrent mode over one sequence of length
      ``T + 1``: ``s_0 .. s_{T-1}`` plus the final next observation, starting from the **stored**
      recurrent state of step 0 (and the stored state wherever a row restarts after ``is_init``).
      Position ``t + 1`` gives ``Q(s_{t+1})``; at the last valid step of a padded row it holds that
      step's ``("next", obs)``, so the final value is bootstrapped from the true next observation.
    * TD target ``r + gamma**k (1 - terminated) Q_target(s', a*)`` with ``k = ("next", "macro_steps")``
      (1 if absent), ``a* = argmax Q_online(s')`` (double DQN) or ``argmax Q_target(s')``.
      Truncation does not cut bootstrapping. With ``n_step > 1`` the rewards of up to ``n_step``
      decisions of the same row are summed (discounted by their own ``gamma**k``) before bootstrapping.
    * ``complete_targets``: only positions whose ``n_step`` target is complete (``n_step`` decisions
      ahead inside the slice, or the episode's end) enter the loss; the slice's last ``n_step - 1``
      decisions are then the targets' tail, so no target is cut short by the slice's end.
    * ``value_rescale``: the network learns ``h(Q)`` with R2D2's ``h(x) = sign(x)(sqrt(|x|+1)-1) +
      1e-3 x``; targets are ``h(G)`` with ``G`` the n-step return bootstrapped from ``h^-1`` of the
      target network's value. Greedy actions are unchanged (``h`` is increasing); the returned
      ``"q_value"`` / ``"target_value"`` diagnostics are in return units (``h^-1`` applied).
    * ``burn_in`` (recurrent nets only): in rows that start mid-episode, the first ``burn_in`` steps
      only warm up the stored (possibly stale) state: no loss, no gradient (R2D2). Rows that start an
      episode (``is_init`` at step 0) have an exact initial state and are trained on every step, so
      short, padded episodes still contribute. Steps with ``"valid"`` False (padding) are excluded.
    * ``clipped_double_q``: a second online network (and target); both regress on
      ``r + gamma^k (1 - term) min_i Q_i_target(s', a_i*)``.
    * ``expert_margin`` / ``expert_weight``: on decisions marked ``"expert"`` (demonstrations), DQfD's
      large-margin loss ``max_a [Q(s, a) + margin (a != a_E)] - Q(s, a_E)`` (Hester et al. 2018),
      weighted and added to ``"loss"``; rows without the key are unaffected.
    * ``auxiliary`` (optional, :class:`~velcro_rl.objectives.boundary_aux.BoundaryAuxiliary`): a head
      on the online network's ``feature_key`` (the decision LSTM's output) regresses the privileged
      peeling boundary at the same steps the TD loss uses; its loss is added to ``"loss"``.

    Assumption: inside a row, an episode may end before the last valid step only by termination (the
    replay never produces rows crossing episodes); a mid-row truncation raises ``ValueError``.

    In keys (``[B, T]``): the network's observation keys and ``("next", obs)``; ``"action"`` one-hot;
    ``("next", "reward")``, ``("next", "terminated")``, optional ``("next", "truncated")``,
    ``("next", "done")``, ``("next", "macro_steps")``, ``"valid"``, ``"priority_weight"`` (importance
    weights of a prioritized sampler, ``[B, T]``); recurrent nets: ``"is_init"`` and the stored
    states. Writes into the input (all ``[B, T, 1]``, detached): ``"td_error"`` (``|delta|``, 0 where
    excluded; for priorities), ``"td_target"`` and ``"q_value"`` (``Q(s_t, a_t)``, first network).
    Returns a TensorDict with ``"loss"`` (optimise this) and the masked means ``"td_error"``,
    ``"q_value"``, ``"target_value"`` (detached diagnostics); with ``auxiliary`` also ``"aux_loss"``
    and the head's mean errors ``"aux_normal_deg"``, ``"aux_direction_deg"``, ``"aux_point_cm"``.

    Args:
        value_network: Q-network TensorDict module writing ``"action_value"`` ``[..., A]``.
        gamma: discount per primitive.
        double_dqn, burn_in, clipped_double_q: see :class:`~velcro_rl.objectives.DQNConfig`.
        loss_function: ``"l2"`` (the mean of the targets) or ``"huber"`` (see ``DQNConfig.loss``).
        n_step: decisions summed before bootstrapping, inside the slice (``n_step_td_target``).
        complete_targets, value_rescale: see above and :class:`~velcro_rl.objectives.DQNConfig`.
        value_network2: second network for ``clipped_double_q`` (default: a re-initialised deep copy).
        auxiliary: optional boundary-prediction head and loss (its parameters are this module's).
        expert_margin, expert_weight: the large-margin loss on demonstration decisions (see above).
        feature_key: the network's intermediate entry the auxiliary head reads (``"q_memory"``).
    """

    @dataclass
    class _AcceptedKeys:
        action: str = "action"
        action_value: str = "action_value"
        reward: str = "reward"
        terminated: str = "terminated"
        truncated: str = "truncated"
        done: str = "done"
        macro_steps: str = "macro_steps"
        is_init: str = "is_init"
        valid: str = VALID
        priority: str = "td_error"
        priority_weight: str = "priority_weight"

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams
    value_network2: TensorDictModule
    value_network2_params: TensorDictParams
    target_value_network2_params: TensorDictParams

    def __init__(
        self,
        value_network: TensorDictModule,
        *,
        gamma: float = 0.96,
        double_dqn: bool = True,
        burn_in: int = 0,
        clipped_double_q: bool = False,
        loss_function: str = "l2",
        value_network2: TensorDictModule | None = None,
        n_step: int = 1,
        complete_targets: bool = False,
        value_rescale: bool = False,
        auxiliary: nn.Module | None = None,
        feature_key: str = "q_memory",
        expert_margin: float = 1.0,
        expert_weight: float = 1.0,
    ):
        super().__init__()
        if not (expert_margin >= 0 and expert_weight >= 0):
            raise ValueError("expert_margin and expert_weight must be >= 0")
        self.expert_margin = float(expert_margin)
        self.expert_weight = float(expert_weight)
        if loss_function not in ("huber", "l2"):
            raise ValueError(f"loss_function must be 'huber' or 'l2', got {loss_function!r}")
        self.obs_keys = observation_keys(value_network)
        self.state_keys = rnn_state_keys(value_network)
        self.double_dqn = double_dqn
        self.burn_in = int(burn_in)
        self.clipped_double_q = clipped_double_q
        self.loss_function = loss_function
        if int(n_step) < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        self.n_step = int(n_step)
        self.complete_targets = bool(complete_targets)
        self.value_rescale = bool(value_rescale)
        self.auxiliary = auxiliary
        self.feature_key = feature_key
        self.register_buffer("gamma", torch.tensor(float(gamma)))
        self.convert_to_functional(value_network, "value_network", create_target_params=True)
        self._networks = ["value_network"]
        if clipped_double_q:
            if value_network2 is None:
                value_network2 = copy.deepcopy(value_network)
                reset_parameters(value_network2)
            self.convert_to_functional(value_network2, "value_network2", create_target_params=True)
            self._networks.append("value_network2")

    # ---------------------------------------------------------------- sequence construction
    def _sequence(self, td: TensorDictBase, valid: torch.Tensor) -> TensorDict:
        """``[B, T + 1]`` inputs: ``s_0..s_{T-1}`` and, after the last valid step, its next obs."""
        B, T = td.shape
        # use_root[:, t]: position t + 1 of the sequence is the root observation of step t + 1
        use_root = torch.cat([valid[:, 1:], valid.new_zeros(B, 1)], dim=1)
        out = {}
        for key in self.obs_keys:
            root, nxt = td.get(key), td.get(("next", key))
            shifted = torch.cat([root[:, 1:], root[:, -1:]], dim=1)
            cond = use_root.reshape(B, T, *([1] * (root.ndim - 2)))
            out[key] = torch.cat([root[:, :1], torch.where(cond, shifted, nxt)], dim=1)
        if self.state_keys:
            ik = self.tensor_keys.is_init
            is_init = td.get(ik).bool()
            tail = torch.cat([is_init[:, 1:], is_init.new_zeros(B, 1, *is_init.shape[2:])], dim=1)
            cond = use_root.reshape(B, T, *([1] * (is_init.ndim - 2)))
            out[ik] = torch.cat([is_init[:, :1], tail & cond], dim=1)
            for key, _ in self.state_keys:
                if key not in td.keys(True):
                    raise KeyError(
                        f"SequenceDQNLoss: stored recurrent state {key!r} missing from the batch; "
                        "append the network's primer to the env (env.append_transform(q.make_primer()))."
                    )
                h = td.get(key)
                shifted = torch.cat([h[:, 1:], torch.zeros_like(h[:, :1])], dim=1)
                cond = use_root.reshape(B, T, *([1] * (h.ndim - 2)))
                out[key] = torch.cat([h[:, :1], torch.where(cond, shifted, torch.zeros_like(shifted))], dim=1)
        return TensorDict(out, batch_size=[B, T + 1], device=td.device)

    def _action_values(
        self, name: str, params: TensorDictParams, seq: TensorDict, grad: bool, features: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Run network ``name`` with ``params`` over ``seq`` (``[B, T + 1]``).

        Returns ``[B, T + 1, A]`` action values and, with ``features``, the network's
        ``feature_key`` entry ``[B, T + 1, width]`` (else ``None``).
        With ``grad`` and burn-in, the first ``burn_in`` steps run as a separate chunk whose final state
        seeds the rest; the state is detached for rows that start mid-episode (no gradient into the
        burn-in) and kept attached for rows that start an episode (their state is exact, see forward).
        """
        net = getattr(self, name)
        key = self.tensor_keys.action_value

        def pick(*outs: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
            values = torch.cat([o[key] for o in outs], dim=1)
            if not features:
                return values, None
            return values, torch.cat([o[self.feature_key] for o in outs], dim=1)

        with params.to_module(net, preserve_module_state=False):
            if not grad:
                with torch.no_grad():
                    return pick(net(seq.clone(False)))
            b = self._burn_in
            if b == 0:
                return pick(net(seq.clone(False)))
            warm = net(seq[:, :b].clone(False))
            rest = seq[:, b:].clone(False)
            starts_episode = seq.get(self.tensor_keys.is_init)[:, 0].reshape(-1)
            restart = rest.get(self.tensor_keys.is_init)[:, 0].reshape(-1)
            for in_key, out_key in self.state_keys:
                h = rest.get(in_key).clone()
                final = warm.get(out_key)[:, -1]
                shape = (-1,) + (1,) * (final.ndim - 1)
                final = torch.where(starts_episode.view(shape), final, final.detach())
                # a row whose episode (re)starts exactly after the burn-in keeps its stored state
                h[:, 0] = torch.where(restart.view(shape), h[:, 0], final)
                rest.set(in_key, h)
            return pick(warm, net(rest))

    @property
    def _burn_in(self) -> int:
        return self.burn_in if self.state_keys else 0

    # ---------------------------------------------------------------- loss
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute the loss on a ``[B, T]`` slice (see class docstring for keys)."""
        td = tensordict
        if td.ndim != 2:
            raise ValueError(f"SequenceDQNLoss expects a [B, T] TensorDict, got batch_size {td.batch_size}")
        B, T = td.shape
        if self.burn_in >= T:
            raise ValueError(f"burn_in ({self.burn_in}) must be smaller than the slice length ({T})")
        if self.complete_targets and T - self._burn_in < self.n_step:
            raise ValueError(
                f"complete_targets with n_step={self.n_step} needs slices of at least burn_in + n_step = "
                f"{self._burn_in + self.n_step} decisions, got {T}: only episode ends would be trained"
            )
        keys = self.tensor_keys
        reward = td.get(("next", keys.reward))
        valid = td.get(keys.valid, None)
        if valid is None:
            valid = torch.ones(B, T, dtype=torch.bool, device=reward.device)
        valid = valid.reshape(B, T).bool()
        terminated = td.get(("next", keys.terminated)).bool()
        macro = td.get(("next", keys.macro_steps), None)
        macro = torch.ones_like(reward, dtype=torch.long) if macro is None else macro
        self._check_rows(td, valid, terminated)
        action = td.get(keys.action).to(reward.dtype)

        seq = self._sequence(td, valid)
        next_values, chosen = [], []
        memory = q_online = None
        for i, name in enumerate(self._networks):
            want = self.auxiliary is not None and i == 0
            q, feat = self._action_values(name, getattr(self, name + "_params"), seq, grad=True, features=want)
            memory = feat if want else memory
            q_online = q if i == 0 else q_online
            q_tgt, _ = self._action_values(name, getattr(self, "target_" + name + "_params"), seq, grad=False)
            chosen.append((q[:, :T] * action).sum(-1, keepdim=True))
            selector = q[:, 1:].detach() if self.double_dqn else q_tgt[:, 1:]
            a_star = selector.argmax(-1, keepdim=True)
            next_values.append(q_tgt[:, 1:].gather(-1, a_star))
        next_value = torch.stack(next_values, 0).min(0).values
        if self.value_rescale:
            next_value = signed_parabolic(next_value)
        returns = n_step_td_target(reward, terminated, macro, next_value, valid, self.gamma, self.n_step).detach()
        target = signed_hyperbolic(returns) if self.value_rescale else returns  # what the network fits

        mask = valid.clone()
        if self.complete_targets:
            mask &= complete_target_mask(valid, self._episode_ends(td, terminated), self.n_step)
        if self._burn_in:
            # burn-in only where the stored state may be stale: rows that start mid-episode
            starts_episode = td.get(keys.is_init).reshape(B, T)[:, 0]
            mask[:, : self._burn_in] &= starts_episode.unsqueeze(-1)
        mask = mask.unsqueeze(-1).to(reward.dtype)
        weight = self._maybe_get_priority_weight(td)
        weight = mask if weight is None else mask * weight.reshape(B, T, 1).to(reward.dtype)
        denom = mask.sum().clamp(min=1.0)
        loss = 0.0
        for c in chosen:
            if self.loss_function == "huber":
                elem = F.smooth_l1_loss(c, target, reduction="none")
            else:
                elem = F.mse_loss(c, target, reduction="none")
            loss = loss + (elem * weight).sum() / denom
        extra = {}
        expert = td.get(EXPERT, None)
        if expert is not None:
            margin_loss, agreement = self._margin_loss(q_online[:, :T], action, expert.reshape(B, T) & (mask[..., 0] > 0))
            loss = loss + self.expert_weight * margin_loss
            extra["margin_loss"] = margin_loss.detach()
            extra["expert_agreement"] = agreement
        if self.auxiliary is not None:
            aux, errors = self.auxiliary(memory[:, :T], td, mask)
            loss = loss + aux
            extra["aux_loss"] = aux.detach()
            extra.update({k: torch.tensor(v) for k, v in errors.items()})
        delta = (chosen[0] - target).detach()
        td.set(keys.priority, delta.abs() * mask)
        # the diagnostics in return units (td_error stays the fitted one, as priorities use it)
        q_chosen = signed_parabolic(chosen[0].detach()) if self.value_rescale else chosen[0].detach()
        td.set("td_target", returns)
        td.set("q_value", q_chosen)
        return TensorDict(
            {
                "loss": loss,
                "td_error": ((delta.abs() * mask).sum() / denom),
                "q_value": ((q_chosen * mask).sum() / denom),
                "target_value": ((returns * mask).sum() / denom),
                **extra,
            },
            batch_size=[],
        )

    def _margin_loss(self, q: torch.Tensor, action: torch.Tensor, expert: torch.Tensor):
        """DQfD's large-margin loss over the ``expert`` decisions of ``q`` ``[B, T, A]``, and the share of
        those decisions where the greedy action is the demonstrator's."""
        n = expert.sum().clamp(min=1).to(q.dtype)
        q_expert = (q * action).sum(-1)
        margins = self.expert_margin * (1.0 - action)
        elem = (q + margins).max(-1).values - q_expert
        agree = (q.argmax(-1) == action.argmax(-1)) & expert
        return (elem * expert).sum() / n, (agree.sum() / n).detach()

    def _episode_ends(self, td: TensorDictBase, terminated: torch.Tensor) -> torch.Tensor:
        """``[B, T]`` bool: the step ends its episode (terminated, truncated or done)."""
        B, T = td.shape
        ended = terminated.reshape(B, T).bool()
        for key in (self.tensor_keys.truncated, self.tensor_keys.done):
            flag = td.get(("next", key), None)
            if flag is not None:
                ended = ended | flag.reshape(B, T).bool()
        return ended

    def _check_rows(self, td: TensorDictBase, valid: torch.Tensor, terminated: torch.Tensor) -> None:
        done = td.get(("next", self.tensor_keys.done), None)
        trunc = td.get(("next", self.tensor_keys.truncated), None)
        ended = trunc.bool() if trunc is not None else (done.bool() if done is not None else None)
        if ended is None:
            return
        ended = ended.reshape(valid.shape) & ~terminated.reshape(valid.shape)
        followed = torch.cat([valid[:, 1:], valid.new_zeros(valid.shape[0], 1)], dim=1)
        if bool((ended & valid & followed).any()):
            raise ValueError(
                "SequenceDQNLoss: a row contains a truncated episode end before its last valid step; "
                "rows must not cross episodes (sample with velcro_rl.training.replay / traj_key slices)."
            )
