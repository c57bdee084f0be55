"""TorchRL transforms for the velcro environment.

* :class:`MacroActionTransform` -- the paper's multi-step action: one decision repeats a primitive up to
  ``tau`` times while the feedback is weak, and returns the stacked tactile samples of all repeats.
* :class:`TactileNetGrip` -- the tactile channels as the net wrench on the tab and the grip squeeze.
* :class:`MaskedObservationNorm` -- frozen per-channel affine normalisation that keeps padded (masked)
  tactile entries exactly zero.
* :func:`estimate_norm_stats` -- masked mean/std from a rollout, the input of :class:`MaskedObservationNorm`.

Stop rule, as read from the paper and the authors' code (REFERENCE.md section 5, paper section III-C):
"the agent keeps the same action for up to k primitive steps *if tactile feedback is weak*"; when the
feedback is "reasonable" it decides again. Both rules therefore **repeat while the feedback is weak** and
stop on the first primitive that produced informative feedback:

* ``"force"`` (paper): weak = the largest force magnitude over the primitive's tactile samples is *below*
  ``force_threshold``; a primitive that met resistance (force >= threshold) ends the macro-step. With
  F1 = columns 0:3 and F2 = columns 6:9 of a sample, the magnitude is (``force_measure``)

  - ``"net"`` (default): ``max_t |F1(t) + F2(t)|``, the net load the tab puts on the gripper. The grip
    squeeze (equal and opposite on the two pads) cancels, leaving the pull of the strip. This is what the
    paper measured (its force magnitudes come from a wrist load sensor, section II) and it is the only
    reading that can fall below a threshold while the fingers hold the tab: the simulator's pads each
    feel the full grip force (65 N by default) at all times.
  - ``"finger"``: ``max_t max(|F1(t)|, |F2(t)|)``, the larger single-fingertip magnitude (grip included).
* ``"displacement"`` (authors' code): weak = the gripper moved freely, i.e. its xyz position changed by
  *at least* ``displacement_fraction * delta`` over the primitive (slack strip, nothing resisting the
  move). A primitive that was held back (moved less than 70 % of ``delta``, the strip resisted) ends the
  macro-step. This is the authors' "stop when the actual move is under 70 % of delta".

A macro-step also ends after ``tau`` primitives and -- always, first -- as soon as a primitive returns
``done``: the transform never steps past the end of an episode (unlike ``FrameSkipTransform``, which lets
dm_control silently reset and sums two episodes' rewards).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from velcro_rl.envs import spec as S

__all__ = [
    "TACTILE_MASK",
    "MACRO_STEPS",
    "STOP_RULES",
    "DEFAULT_FORCE_THRESHOLD",
    "FORCE_MEASURES",
    "MacroActionTransform",
    "MaskedObservationNorm",
    "WORKER_INDEX",
    "WorkerIndex",
    "estimate_norm_stats",
]

TACTILE_MASK = "tactile_mask"
"""bool [tau * n]: True where the stacked ``tactile`` row holds a real sample, False for zero padding."""
MACRO_STEPS = "macro_steps"
"""int64 [1]: number of primitives k executed by the last decision (0 right after reset)."""
STOP_RULES = ("force", "displacement")
DEFAULT_FORCE_THRESHOLD = 15.0
"""N, compared with the peak *net* fingertip force |F1 + F2| of a primitive (``force_measure="net"``).

How it was chosen: from the simulator's own tactile-void map (``studies/mechanics/fidelity.py --only void``, simulator
at commit c658892, flat strip, straight pulls at angles theta after pre-peeling a fraction eta): every pull
of the fully attached strip (eta = 0, all 13 angles) peaks at 26 N or more, while once part of the strip is
peeled (eta >= 0.1) the moves that only take up slack (theta <= 75 deg) peak at 1-10.3 N and real pulls reach
10-110 N. 15 N sits in the gap between those slack moves and the weakest pull of an attached strip
(geometric mean of 10.3 and 26 N ~ 16 N), so macro-steps run through the void and stop on resistance.
Under a uniform random policy on case1 (300 primitives, seed 0; random play seldom peels, so it rarely
reaches the void) 17 % of primitives are then weak and tau = 8 macro-steps average 1.2 primitives (60
decisions); the first candidate, 5 N (a bit above one hook's 4 N break force), left 6 % weak and
macro-steps of exactly 1.0 primitive, i.e. a multi-step agent that silently acts as a single-step one. Re-check with ``benchmarks/collection.py --force-stats`` and the void map whenever the
simulator's stiffnesses or grip change. With ``force_measure="finger"`` the threshold must exceed the grip
force (65 N per pad), otherwise no primitive is ever weak.

Re-checked on the recalibrated mechanics (2026-12-15, commit 0103fdb, same void map): at eta = 0 every
pull peaks at 11.8 N or more (38.7 N or more except the pull along the surface over the strip); at
eta >= 0.1 the slack moves peak at 1.0-1.5 N and the pulls that load the strip at 26-177 N, with the
45-90 degree pulls of a partly peeled strip (3.8-23.5 N) in between. 15 N still separates the slack
from the load. In the first 45-minute case-2 run the multi-step agent averaged 1.09
primitives per decision."""
FORCE_MEASURES = ("net", "finger")

_F1 = slice(0, 3)
_F2 = slice(6, 9)


class MacroActionTransform(Transform):
    """Repeat the chosen primitive up to ``tau`` times while the feedback is weak.

    Must be the first transform on an unbatched ``DMControlWrapper`` (before anything that changes the
    action or the observations it reads), and inside each worker of a batched env.

    Output, per decision (all other entries, e.g. ``position`` and ``status``, come from the last primitive):

    * ``"tactile"`` ``[tau * n, 12]``: the ``n`` tactile samples of each of the k primitives, in order, then
      zero padding. After reset: the reset observation's samples in the first ``n`` rows. (Any other
      env's observation works as ``tactile_key``: ``[n, C]`` per step, or a vector ``[C]`` as one
      sample, e.g. ``examples/macro_drqn_cartpole.py``.)
    * ``"tactile_mask"`` bool ``[tau * n]``: ``True`` for the first ``k * n`` rows (``n`` after reset).
    * ``"macro_steps"`` int64 ``[1]``: k in ``1..tau`` (0 after reset); use ``gamma ** k`` as discount.
    * ``"reward"``: the sum of the k primitive rewards; done/terminated/truncated of the last primitive.

    Args:
        tau: maximum number of primitives per decision; ``tau=1`` is the single-step agent.
        stop_rule: ``"force"`` or ``"displacement"`` (see the module docstring for the direction).
        force_threshold: N; a primitive whose largest force magnitude is below it is "weak".
        displacement_fraction: a primitive that moved the gripper by at least this fraction of ``delta`` is
            "weak" (free motion).
        delta: nominal displacement of one primitive (m).
        force_measure: ``"net"`` (sum of both fingertip forces) or ``"finger"`` (larger single fingertip
            force), see the module docstring.
        tactile_key, position_key, mask_key, macro_steps_key: entry names.
    """

    def __init__(
        self,
        tau: int = 8,
        stop_rule: str = "force",
        force_threshold: float = DEFAULT_FORCE_THRESHOLD,
        displacement_fraction: float = 0.7,
        delta: float = 0.06,
        force_measure: str = "net",
        *,
        tactile_key: str = S.TACTILE,
        position_key: str = S.POSITION,
        mask_key: str = TACTILE_MASK,
        macro_steps_key: str = MACRO_STEPS,
    ):
        if int(tau) < 1:
            raise ValueError(f"tau must be >= 1, got {tau}")
        if stop_rule not in STOP_RULES:
            raise ValueError(f"stop_rule must be one of {STOP_RULES}, got {stop_rule!r}")
        if force_measure not in FORCE_MEASURES:
            raise ValueError(f"force_measure must be one of {FORCE_MEASURES}, got {force_measure!r}")
        if force_threshold < 0 or not 0 < displacement_fraction or delta <= 0:
            raise ValueError("force_threshold >= 0, displacement_fraction > 0 and delta > 0 are required")
        super().__init__(in_keys=[], out_keys=[tactile_key, mask_key, macro_steps_key])
        self.tau = int(tau)
        self.stop_rule = stop_rule
        self.force_threshold = float(force_threshold)
        self.displacement_fraction = float(displacement_fraction)
        self.delta = float(delta)
        self.force_measure = force_measure
        self.tactile_key = tactile_key
        self.position_key = position_key
        self.mask_key = mask_key
        self.macro_steps_key = macro_steps_key
        self._n_samples: int | None = None
        self._last_position: torch.Tensor | None = None

    # ------------------------------------------------------------------ feedback classification
    def is_weak(self, primitive: TensorDictBase) -> bool:
        """Whether one primitive's output counts as weak feedback (so the primitive may be repeated).

        Uses (and, for the displacement rule, needs) the position before the primitive, which the
        transform records at reset and after every primitive.
        """
        if self.stop_rule == "force":
            return bool(self.peak_force(primitive.get(self.tactile_key)) < self.force_threshold)
        position = primitive.get(self.position_key)[..., :3]
        moved = torch.linalg.vector_norm(position - self._last_position)
        return bool(moved >= self.displacement_fraction * self.delta)

    def peak_force(self, tactile: torch.Tensor) -> torch.Tensor:
        """Largest force magnitude (``force_measure``) over the samples of ``tactile`` ``[..., n, 12]``."""
        f1, f2 = tactile[..., _F1], tactile[..., _F2]
        if self.force_measure == "net":
            return torch.linalg.vector_norm(f1 + f2, dim=-1).max()
        return torch.maximum(torch.linalg.vector_norm(f1, dim=-1), torch.linalg.vector_norm(f2, dim=-1)).max()

    # ------------------------------------------------------------------ env hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._check_unbatched(tensordict_reset)
        tactile = tensordict_reset.get(self.tactile_key)
        self._record_position(tensordict_reset)
        return self._write(tensordict_reset, [tactile], 0)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        parent = self.parent
        if parent is None:
            raise RuntimeError("MacroActionTransform must be attached to a TransformedEnv")
        reward_key = parent.reward_key
        tactiles = [next_tensordict.get(self.tactile_key)]
        reward = next_tensordict.get(reward_key)
        k = 1
        while k < self.tau and not next_tensordict.get("done").any() and self.is_weak(next_tensordict):
            self._record_position(next_tensordict)
            # same action: ``tensordict`` is the input of this decision, left unchanged by the base env
            next_tensordict = parent._step(tensordict)
            tactiles.append(next_tensordict.get(self.tactile_key))
            reward = reward + next_tensordict.get(reward_key)
            k += 1
        self._record_position(next_tensordict)
        next_tensordict.set(reward_key, reward)
        return self._write(next_tensordict, tactiles, k)

    def _record_position(self, data: TensorDictBase) -> None:
        if self.stop_rule == "displacement":
            self._last_position = data.get(self.position_key)[..., :3].clone()

    def _write(self, data: TensorDictBase, tactiles: Sequence[torch.Tensor], k: int) -> TensorDictBase:
        # a vector observation ``[C]`` (another env's) is one sample per primitive: ``[1, C]``
        tactiles = [t.unsqueeze(-2) if t.ndim == 1 else t for t in tactiles]
        first = tactiles[0]
        n, channels = first.shape[-2:]
        if self._n_samples is None:
            self._n_samples = n
        elif n != self._n_samples:
            raise RuntimeError(f"tactile sample count changed from {self._n_samples} to {n}")
        if self.tau == 1:
            stacked = first
        else:
            stacked = first.new_zeros(self.tau * n, channels)
            used = len(tactiles) * n
            stacked[:used] = torch.cat(list(tactiles), dim=0) if len(tactiles) > 1 else first
        mask = torch.zeros(self.tau * n, dtype=torch.bool, device=first.device)
        mask[: max(k, 1) * n] = True
        data.set(self.tactile_key, stacked)
        data.set(self.mask_key, mask)
        data.set(self.macro_steps_key, torch.tensor([k], dtype=torch.int64, device=first.device))
        return data

    def _check_unbatched(self, data: TensorDictBase) -> None:
        if data.batch_dims:
            raise RuntimeError(
                "MacroActionTransform works on one unbatched env; put it inside each worker of a batched env"
            )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("MacroActionTransform steps its parent env and only works inside a TransformedEnv")

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if observation_spec.shape:
            raise RuntimeError("MacroActionTransform expects an unbatched parent env")
        tactile = observation_spec[self.tactile_key]
        n, channels = tactile.shape[-2:] if len(tactile.shape) >= 2 else (1, tactile.shape[-1])
        self._n_samples = int(n)
        rows = self.tau * self._n_samples
        device = tactile.device
        observation_spec[self.tactile_key] = Unbounded(shape=(rows, channels), dtype=tactile.dtype, device=device)
        observation_spec[self.mask_key] = Categorical(n=2, shape=(rows,), dtype=torch.bool, device=device)
        observation_spec[self.macro_steps_key] = Bounded(
            low=0, high=self.tau, shape=(1,), dtype=torch.int64, device=device
        )
        return observation_spec

    def __repr__(self) -> str:
        rule = (
            f"force_threshold={self.force_threshold}, force_measure={self.force_measure!r}"
            if self.stop_rule == "force"
            else f"displacement_fraction={self.displacement_fraction}, delta={self.delta}"
        )
        return f"{type(self).__name__}(tau={self.tau}, stop_rule={self.stop_rule!r}, {rule})"


WORKER_INDEX = "worker_index"
"""int64 [1]: which collector worker's env produced an entry (Ray collection, see ``WorkerIndex``)."""


class WorkerIndex(Transform):
    """Write a constant ``worker_index`` into every reset and step of one worker's env.

    TorchRL's Ray collector gives each remote collector its own trajectory counter, so two workers
    both number their episodes 0, 1, 2, ...; with the worker's index beside each entry the learner
    can make the ids unique before a replay that groups decisions by trajectory glues two workers'
    episodes together.
    """

    def __init__(self, index: int, key: str = WORKER_INDEX):
        super().__init__(in_keys=[], out_keys=[key])
        self.index, self.key = int(index), key

    def _value(self, device) -> torch.Tensor:
        return torch.tensor([self.index], dtype=torch.int64, device=device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.key, self._value(tensordict_reset.device))
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.key, self._value(next_tensordict.device))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.key] = Bounded(low=self.index, high=self.index, shape=(1,), dtype=torch.int64,
                                             device=observation_spec.device)
        return observation_spec


TACTILE_BASES = ("fingers", "net_grip")
"""How the 12 tactile channels are expressed (:class:`TactileNetGrip`)."""


class TactileNetGrip(Transform):
    """Re-expresses each tactile sample's two fingertip wrenches as their net and their grip part.

    A sample ``[F1, T1, F2, T2]`` (finger 1 force and torque, then finger 2's) becomes
    ``[F1 + F2, T1 + T2, (F1 - F2) / 2, (T1 - T2) / 2]``: the net wrench the tab puts on the gripper
    (what a wrist sensor reads, as on the paper's robot) and the equal and opposite squeeze. It is an
    invertible linear change of basis, so it adds and removes nothing; it changes what a per-channel
    normaliser and a network's first layer see. Each pad feels the full grip (65 N by default) at all
    times, in the world frame along the closing axis, which turns with the strip's heading; so on
    the fingers' basis the pull of the strip (0 to ~150 N) is a small difference between two large
    channels, with no channel of its own for the per-channel normaliser to scale. On this basis it is
    channels 0:3, normalised by its own spread. Zero padding stays zero.

    Place it after the macro-action transform (whose stop rule reads the fingers' forces) and before the
    normaliser (whose statistics should be those of the new channels).
    """

    def __init__(self, key: str = S.TACTILE):
        super().__init__(in_keys=[key], out_keys=[key])

    @staticmethod
    def to_net_grip(tactile: torch.Tensor) -> torch.Tensor:
        """``[..., 12]`` fingers' channels -> ``[..., 12]`` net and grip channels (see the class)."""
        first, second = tactile[..., 0:6], tactile[..., 6:12]
        return torch.cat([first + second, (first - second) / 2], dim=-1)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        value = next_tensordict.get(key, None)
        if value is None:
            raise KeyError(f"{type(self).__name__}: {key!r} not found")
        if value.shape[-1] != S.TACTILE_CHANNELS:
            raise ValueError(f"{type(self).__name__}: {key!r} has {value.shape[-1]} channels, expected "
                             f"{S.TACTILE_CHANNELS}")
        next_tensordict.set(key, self.to_net_grip(value))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Apply the change of basis outside an env (same rule as in the env)."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)


class MaskedObservationNorm(Transform):
    """Frozen affine normalisation ``(x - loc) / scale`` of selected observations.

    ``loc``/``scale`` broadcast against the trailing dims (for ``tactile`` ``[tau*n, 12]`` they are
    per-channel ``[12]``). Entries whose mask (``masks[key]``, a bool entry of shape ``x.shape[:-1]``) is
    False are set to exactly 0 after normalisation, so zero padding stays zero padding. The statistics are
    buffers (they travel with ``state_dict``) and are never updated; export them with :meth:`state`.

    Args:
        stats: ``{key: {"loc": tensor, "scale": tensor}}``, e.g. from :func:`estimate_norm_stats`.
        masks: ``{key: mask_key}`` for masked entries (default ``{"tactile": "tactile_mask"}``; keys not in
            ``stats`` are ignored).
    """

    def __init__(self, stats: Mapping[str, Mapping[str, torch.Tensor]], masks: Mapping[str, str] | None = None):
        keys = list(stats)
        super().__init__(in_keys=keys, out_keys=keys)
        masks = {S.TACTILE: TACTILE_MASK} if masks is None else dict(masks)
        self._masks = {k: v for k, v in masks.items() if k in stats}
        for i, key in enumerate(keys):
            loc = torch.as_tensor(stats[key]["loc"], dtype=torch.float32).detach().clone()
            scale = torch.as_tensor(stats[key]["scale"], dtype=torch.float32).detach().clone()
            if (scale <= 0).any() or not torch.isfinite(scale).all() or not torch.isfinite(loc).all():
                raise ValueError(f"invalid normalisation statistics for {key!r}")
            self.register_buffer(f"_loc_{i}", loc)
            self.register_buffer(f"_scale_{i}", scale)

    def _stats(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return getattr(self, f"_loc_{i}"), getattr(self, f"_scale_{i}")

    def state(self) -> dict[str, dict[str, torch.Tensor]]:
        """Copy of the statistics, ``{key: {"loc": ..., "scale": ...}}`` (what the constructor takes)."""
        out = {}
        for i, key in enumerate(self.in_keys):
            loc, scale = self._stats(i)
            out[key] = {"loc": loc.clone(), "scale": scale.clone()}
        return out

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for i, key in enumerate(self.in_keys):
            value = next_tensordict.get(key, None)
            if value is None:
                if self.missing_tolerance:
                    continue
                raise KeyError(f"{self}: {key!r} not found")
            loc, scale = self._stats(i)
            out = (value - loc.to(value.dtype)) / scale.to(value.dtype)
            mask_key = self._masks.get(key)
            if mask_key is not None:
                mask = next_tensordict.get(mask_key)
                out = out.masked_fill(~mask.unsqueeze(-1), 0.0)
            next_tensordict.set(key, out)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Normalise a tensordict outside an env (e.g. replay-buffer data); same rule as in the env."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self.in_keys:
            if key in observation_spec.keys():
                old = observation_spec[key]
                observation_spec[key] = Unbounded(shape=old.shape, dtype=old.dtype, device=old.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(keys={list(self.in_keys)}, masks={self._masks})"


def estimate_norm_stats(
    data: TensorDictBase,
    keys: Sequence[str],
    masks: Mapping[str, str] | None = None,
    min_scale: float = 1e-6,
) -> dict[str, dict[str, torch.Tensor]]:
    """Per-channel mean and standard deviation of ``keys`` over all batch and sample dims of ``data``.

    For a masked key (``masks[key]``, default ``{"tactile": "tactile_mask"}``) only rows whose mask is True
    count. A channel whose std is below ``min_scale`` (constant) gets scale 1, so it is only centred.
    """
    masks = {S.TACTILE: TACTILE_MASK} if masks is None else dict(masks)
    stats = {}
    for key in keys:
        value = data.get(key).double()
        mask_key = masks.get(key)
        if mask_key is not None and mask_key in data.keys():
            rows = value[data.get(mask_key)]
        else:
            rows = value.reshape(-1, value.shape[-1])
        if rows.shape[0] < 2:
            raise ValueError(f"not enough samples to estimate statistics of {key!r}")
        loc = rows.mean(0)
        std = rows.std(0)
        scale = torch.where(std > min_scale, std, torch.ones_like(std))
        stats[key] = {"loc": loc.float(), "scale": scale.float()}
    return stats
