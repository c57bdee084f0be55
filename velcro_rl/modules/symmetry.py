"""Quarter-turn symmetry for the Q-network: ``Q(o, a) = mean_k Q'(g_k o, g_k a)`` (``agent.qnet.symmetry=c4``).

Why: the task is symmetric under quarter turns about the world's vertical (:mod:`velcro_rl.envs.frames`),
yet every learned world-frame agent used one horizontal axis pair and lifted otherwise (docs/results/learning.md). Averaging one network over the four turns of its input makes the policy
equivariant by construction: a peel learnt for strips pointing +x is the same peel, turned, for strips
pointing +y, -x and -y, and each training episode teaches all four. The grasp frame
(``grasp_frame=True``) reaches the symmetry differently, by handing the agent the heading; this wrapper
keeps the world frame, so a no-force agent stays blind to the heading and touch is what tells the
quadrant.

How: copy ``k`` of the observations is expressed in the frame turned by ``k`` quarter turns
(:func:`velcro_rl.envs.frames.to_frame`, applied to each 3-vector of ``"tactile"`` and ``"position"``),
the wrapped value network scores the frame's six primitives, and the scores are put back in world order
(frame primitive ``b`` is world primitive ``frames.world_action(b, k)``) and averaged. The four copies
are a batch dimension of the wrapped network, so its LSTM keeps one state per copy: the stored
recurrent state is ``[..., 4, layers, hidden]`` (:func:`quarter_turn_primer`).

The equivariance is exact for the network: ``Q(g_j o)[b] == Q(o)[world_action(b, j)]`` when the
observations' normalisation is itself symmetric (zero offset and one scale for the two horizontal
components of each vector, :func:`quarter_turn_norm_state`). The simulator's symmetry is close, not
exact (the tilt order and the gripper's hinge chain, see :mod:`velcro_rl.envs.frames`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.modules import LSTMModule

from velcro_rl.envs import frames, spec

TURNS = 4
_ACTION_VALUE = "action_value"
# observation key -> number of 3-vectors in its last dimension
_VECTOR_KEYS = {spec.TACTILE: spec.TACTILE_CHANNELS // 3, spec.POSITION: 2}


def _frame_index() -> torch.Tensor:
    """``[4, A]``: ``index[k, a]`` = the frame-``k`` index of world primitive ``a``."""
    n = len(spec.ACTION_DIRECTIONS)
    index = torch.empty(TURNS, n, dtype=torch.long)
    for k in range(TURNS):
        for b in range(n):
            index[k, frames.world_action(b, k)] = b
    return index


# built once: the collector's policy turns every observation four times per decision
_ROTATIONS = torch.stack([torch.as_tensor(frames.turn_matrix(k), dtype=torch.float32) for k in range(TURNS)])


def turn_vectors(x: torch.Tensor, turns: int) -> torch.Tensor:
    """``x [..., 3 m]`` (``m`` stacked 3-vectors) expressed in the frame turned by ``turns`` quarter turns."""
    rot = _ROTATIONS[int(turns) % TURNS].to(dtype=x.dtype, device=x.device)
    return (x.reshape(*x.shape[:-1], -1, 3) @ rot).reshape(x.shape)


class QuarterTurnAverage(TensorDictModuleBase):
    """Runs ``value_net`` on the four quarter turns of the observations and averages its action values.

    In keys: those of ``value_net``; its recurrent states (if any) are read and written with an extra
    turn dimension before their own, ``[..., 4, layers, hidden]``. Out keys: ``"action_value"``
    ``[..., A]`` in world order and, for a recurrent ``value_net``, ``("next", <state>)``. The wrapped
    network's intermediates (features, memory) are not exposed.

    Args:
        value_net: the modules from the observations to ``"action_value"``
            (:func:`velcro_rl.modules.qnet.value_modules`).
        recurrent: whether ``value_net`` holds an :class:`~torchrl.modules.LSTMModule`.
    """

    def __init__(self, value_net: TensorDictSequential, recurrent: bool):
        super().__init__()
        self.value_net = value_net
        # a plain list, so the LSTM is not registered twice (it lives in value_net)
        self._lstm = [m for m in value_net.modules() if isinstance(m, LSTMModule)][:1]
        if recurrent != (self.lstm is not None):
            raise ValueError("QuarterTurnAverage: `recurrent` does not match the wrapped network")
        self.state_keys = [] if self.lstm is None else list(self.lstm.in_keys[1:3])
        self.in_keys = list(value_net.in_keys)
        self.out_keys = [_ACTION_VALUE] + [("next", k) for k in self.state_keys]
        self.register_buffer("frame_index", _frame_index(), persistent=False)

    @property
    def lstm(self) -> LSTMModule | None:
        """The wrapped decision LSTM, or ``None``."""
        return self._lstm[0] if self._lstm else None

    def _turn_axis(self, lead: torch.Size) -> int:
        # The LSTM in recurrent mode reads time as the last batch dimension: the turn goes before it.
        if self.lstm is not None and self.lstm.recurrent_mode:
            if len(lead) == 0:
                raise ValueError("QuarterTurnAverage in recurrent mode needs a time dimension")
            return len(lead) - 1
        return len(lead)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # noqa: D102
        lead = tensordict.batch_size
        axis = self._turn_axis(lead)
        n = len(lead)
        entries = {}
        for key in self.in_keys:
            value = tensordict.get(key, None)
            if value is None:
                continue
            if key in self.state_keys:  # [*lead, 4, layers, hidden] -> turn axis in place
                entries[key] = value.movedim(n, axis)
            elif key in _VECTOR_KEYS:
                entries[key] = torch.stack([turn_vectors(value, k) for k in range(TURNS)], dim=axis)
            else:  # masks, is_init: the same for every turn
                value = value.unsqueeze(axis)
                entries[key] = value.expand(*value.shape[:axis], TURNS, *value.shape[axis + 1:])
        batch = [*lead[:axis], TURNS, *lead[axis:]]
        out = self.value_net(TensorDict(entries, batch_size=batch, device=tensordict.device))
        values = out.get(_ACTION_VALUE).movedim(axis, n)  # [*lead, 4, A], frame order per turn
        index = self.frame_index.expand(*lead, TURNS, values.shape[-1])
        tensordict.set(_ACTION_VALUE, torch.gather(values, -1, index).mean(-2))
        for key in self.state_keys:
            tensordict.set(("next", key), out.get(("next", key)).movedim(axis, n))
        return tensordict


def quarter_turn_primer(lstm: LSTMModule):
    """``TensorDictPrimer`` of the wrapped LSTM's state with the turn dimension: ``[4, layers, hidden]``."""
    from torchrl.data import Unbounded
    from torchrl.envs import TensorDictPrimer

    layers = lstm.lstm.num_layers
    return TensorDictPrimer(
        {
            lstm.in_keys[1]: Unbounded(shape=(TURNS, layers, lstm.lstm.hidden_size)),
            lstm.in_keys[2]: Unbounded(shape=(TURNS, layers, lstm.lstm.hidden_size)),
        },
        expand_specs=True,
    )


def quarter_turn_norm_state(norm_state: dict) -> dict:
    """Normalisation statistics made symmetric under quarter turns (a new dict).

    For each 3-vector of ``"tactile"`` and ``"position"``, both horizontal components get offset 0 and
    the same scale, the root mean square of the two about zero (``sqrt((s_x^2 + l_x^2 + s_y^2 + l_y^2) /
    2)``); the vertical component keeps its statistics. Turning a normalised observation is then the same
    as normalising the turned one, which exact equivariance needs. Other keys are copied unchanged.
    """
    out = {}
    for key, stats in norm_state.items():
        loc = torch.as_tensor(stats["loc"]).clone()
        scale = torch.as_tensor(stats["scale"]).clone()
        if key in _VECTOR_KEYS:
            if loc.shape[-1:] != (3 * _VECTOR_KEYS[key],) or scale.shape != loc.shape:
                raise ValueError(f"normalisation statistics of {key!r} must be per channel, got {tuple(loc.shape)}")
            loc3, scale3 = loc.reshape(-1, 3), scale.reshape(-1, 3)
            horizontal = ((scale3[:, :2] ** 2 + loc3[:, :2] ** 2).mean(-1)).sqrt()
            scale3[:, :2] = horizontal.unsqueeze(-1)
            loc3[:, :2] = 0.0
            loc, scale = loc3.reshape(loc.shape), scale3.reshape(scale.shape)
        out[key] = {"loc": loc, "scale": scale}
    return out


def is_quarter_turn_symmetric(norm_state: dict, atol: float = 1e-6) -> bool:
    """Whether :func:`quarter_turn_norm_state` would leave ``norm_state`` unchanged."""
    fixed = quarter_turn_norm_state(norm_state)
    return all(
        torch.allclose(torch.as_tensor(norm_state[k][n]), fixed[k][n], atol=atol)
        for k in fixed for n in ("loc", "scale")
    )


__all__ = [
    "TURNS",
    "QuarterTurnAverage",
    "is_quarter_turn_symmetric",
    "quarter_turn_norm_state",
    "quarter_turn_primer",
    "turn_vectors",
]


def symmetric_norm_state(norm_state: dict | None, estimate) -> dict:
    """The normalisation statistics of a quarter-turn-averaged network (``agent.qnet.symmetry=c4``):
    ``estimate()`` made symmetric on a fresh run (``norm_state`` None); on resume the checkpoint's
    ``norm_state``, which must already be symmetric (else ``ValueError``)."""
    if norm_state is None:
        return quarter_turn_norm_state(estimate())
    if not is_quarter_turn_symmetric(norm_state):
        raise ValueError(
            "agent.qnet.symmetry=c4 needs quarter-turn-symmetric normalisation statistics, and the "
            "checkpoint's are not (was it trained without the symmetry?)"
        )
    return norm_state
