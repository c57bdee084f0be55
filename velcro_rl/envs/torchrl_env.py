"""TorchRL environment factory for the velcro task.

Pipeline built by :func:`make_env` (per worker, in this order)::

    DMControlWrapper(control.Environment)        # OneHot(6) action, float64 observations
    -> MacroActionTransform(tau, stop rule)      # first: stacks tactile, sums rewards, never steps past done
    -> DoubleToFloat                             # float32 observations and reward
    -> TactileNetGrip (tactile_basis="net_grip") # net wrench + grip squeeze instead of the two fingers
    -> ExcludeTransform (obs ablation)           # no_force: drop tactile + tactile_mask; no_position: position
    -> MaskedObservationNorm (normalize=True)    # frozen statistics, padded tactile stays exactly 0
    -> InitTracker, StepCounter, RewardSum       # is_init, step_count (decisions), episode_reward
    -> policy_primers                            # e.g. LSTMModule(...).make_tensordict_primer()

Produced entries (root and ``"next"``): ``tactile`` float32 ``[tau*n, 12]`` (n = 15 samples per primitive),
``tactile_mask`` bool ``[tau*n]``, ``position`` float32 ``[6]``, ``status`` float32 ``[4]`` (diagnostics:
success, lost_hold, diverged, peeled fraction -- never a policy input, see :func:`policy_observation_keys`),
``macro_steps`` int64 ``[1]``, ``is_init``, ``step_count``, ``episode_reward``, ``reward``, ``done``,
``terminated``, ``truncated``, the primers' keys, and ``action`` (one-hot, long, ``[6]``). With
``privileged=True`` in ``task_kwargs`` also ``boundary_point``/``boundary_normal``/``boundary_direction``
(unnormalised). :func:`make_eval_env` adds ``geometry_index`` int64 ``[1]``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from dm_control.rl import control
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    ExcludeTransform,
    InitTracker,
    ParallelEnv,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.envs.libs.dm_control import DMControlWrapper

from velcro_rl.envs import spec as S
from velcro_rl.envs.transforms import (
    DEFAULT_FORCE_THRESHOLD,
    MACRO_STEPS,
    TACTILE_BASES,
    TACTILE_MASK,
    MacroActionTransform,
    MaskedObservationNorm,
    TactileNetGrip,
    estimate_norm_stats,
)

__all__ = [
    "DEFAULT_DELTA",
    "DEFAULT_FORCE_THRESHOLD",
    "GEOMETRY_INDEX",
    "NORM_SEED_OFFSET",
    "OBS_MODES",
    "EnvConfig",
    "GeometryCycleEnvironment",
    "make_env",
    "make_eval_env",
    "make_dm_env",
    "estimate_normalizer_state",
    "find_transform",
    "normalizer_state",
    "policy_observation_keys",
]

DmEnvFactory = Callable[[int | None], control.Environment]

OBS_MODES = ("full", "no_force", "no_position")
GEOMETRY_INDEX = "geometry_index"
DEFAULT_DELTA = 0.06
"""Fallback primitive length (m; the authors' 6 cm) when the dm_control task exposes no ``delta``."""
NORM_SEED_OFFSET = 1_000_003
"""The statistics rollout uses its own env seeded ``cfg.seed + NORM_SEED_OFFSET``, so estimating them does
not change the training env's episodes."""


@dataclasses.dataclass
class EnvConfig:
    """Everything that defines the TorchRL velcro env.

    Attributes:
        name: registered environment (``flat``, ``tilted``, ``cylinder``, ``case1``..``case3``, ``train``)
            or a ``Geometry`` for ``velcro_rl.envs.load``.
        seed: seed of the (first) env; worker ``i`` of a batched env uses ``seed + i``.
        tau: maximum primitives per decision (1 = single-step agent; the paper's ablation: 1, 2, 4, 8).
        stop_rule: ``"force"`` (paper) or ``"displacement"`` (authors' code); both repeat while the
            feedback is weak, see :mod:`velcro_rl.envs.transforms`.
        force_threshold: N, see :data:`DEFAULT_FORCE_THRESHOLD`.
        force_measure: ``"net"`` (|F1 + F2|, the tab's net load; default) or ``"finger"`` (max single
            fingertip |F|, which includes the grip squeeze), see :mod:`velcro_rl.envs.transforms`.
        displacement_fraction: fraction of ``delta`` a free primitive moves (authors: 0.7).
        delta: primitive length (m); ``None`` reads ``task.params.delta`` (or ``task.delta``) of the
            dm_control env, else :data:`DEFAULT_DELTA`.
        obs: ``"full"``, ``"no_force"`` (no tactile) or ``"no_position"``.
        tactile_basis: ``"fingers"`` (each fingertip's force and torque, as the sensors read them) or
            ``"net_grip"`` (their sum, the net wrench on the tab, and half their difference, the grip;
            :class:`~velcro_rl.envs.transforms.TactileNetGrip`). What the policy sees only.
        normalize: normalise ``tactile``/``position`` with frozen statistics.
        norm_steps: decisions of the random-policy rollout that estimates the statistics.
        num_workers: > 1 gives a ``ParallelEnv`` (each worker holds the full transformed env).
        task_kwargs: forwarded to ``velcro_rl.envs.load``.
    """

    name: Any = "train"
    seed: int = 0
    tau: int = 8
    stop_rule: str = "force"
    force_threshold: float = DEFAULT_FORCE_THRESHOLD
    force_measure: str = "net"
    displacement_fraction: float = 0.7
    delta: float | None = None
    obs: str = "full"
    tactile_basis: str = "fingers"
    normalize: bool = True
    norm_steps: int = 100
    num_workers: int = 1
    task_kwargs: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.obs not in OBS_MODES:
            raise ValueError(f"obs must be one of {OBS_MODES}, got {self.obs!r}")
        if self.tactile_basis not in TACTILE_BASES:
            raise ValueError(f"tactile_basis must be one of {TACTILE_BASES}, got {self.tactile_basis!r}")
        if self.stop_rule not in ("force", "displacement"):
            raise ValueError(f"stop_rule must be 'force' or 'displacement', got {self.stop_rule!r}")
        if int(self.tau) < 1 or int(self.num_workers) < 1:
            raise ValueError("tau and num_workers must be >= 1")


def policy_observation_keys(cfg: EnvConfig) -> tuple[str, ...]:
    """The observation entries a policy may read for ``cfg.obs`` (``status`` and privileged keys never)."""
    keys = []
    if cfg.obs != "no_force":
        keys += [S.TACTILE, TACTILE_MASK]
    if cfg.obs != "no_position":
        keys.append(S.POSITION)
    return tuple(keys)


def make_dm_env(cfg: EnvConfig, seed: int | None) -> control.Environment:
    """The simulator's dm_control env for ``cfg`` (``velcro_rl.envs.load``)."""
    from velcro_rl import envs

    load = getattr(envs, "load", None)
    if load is None:
        raise RuntimeError("velcro_rl.envs.load is not available yet; pass dm_env_factory=")
    return load(cfg.name, seed=seed, **cfg.task_kwargs)


def _task_delta(dm_env: control.Environment) -> float:
    """Primitive length of the dm_control task: ``task.params.delta`` (the simulator), ``task.delta``."""
    task = getattr(dm_env, "task", None)
    for owner, attr in ((getattr(task, "params", None), "delta"), (task, "delta"), (task, "action_delta")):
        value = getattr(owner, attr, None)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
            return float(value)
    return DEFAULT_DELTA


def _macro_transform(cfg: EnvConfig, dm_env: control.Environment) -> MacroActionTransform:
    return MacroActionTransform(
        tau=cfg.tau,
        stop_rule=cfg.stop_rule,
        force_threshold=cfg.force_threshold,
        force_measure=cfg.force_measure,
        displacement_fraction=cfg.displacement_fraction,
        delta=cfg.delta if cfg.delta is not None else _task_delta(dm_env),
    )


def _ablation(cfg: EnvConfig) -> list[Transform]:
    if cfg.obs == "no_force":
        return [ExcludeTransform(S.TACTILE, TACTILE_MASK)]
    if cfg.obs == "no_position":
        return [ExcludeTransform(S.POSITION)]
    return []


def _norm_keys(cfg: EnvConfig) -> list[str]:
    return [k for k in (S.TACTILE, S.POSITION) if k in policy_observation_keys(cfg)]


def _build_single(
    cfg: EnvConfig,
    seed: int | None,
    norm_state: dict | None,
    policy_primers: Sequence[Transform],
    dm_env_factory: DmEnvFactory | None,
    *,
    normalize: bool,
    bookkeeping: bool = True,
) -> TransformedEnv:
    dm_env = dm_env_factory(seed) if dm_env_factory is not None else make_dm_env(cfg, seed)
    transforms: list[Transform] = [_macro_transform(cfg, dm_env), DoubleToFloat()]
    if cfg.tactile_basis == "net_grip" and cfg.obs != "no_force":
        transforms.append(TactileNetGrip())
    transforms += _ablation(cfg)
    if normalize:
        if norm_state is None:
            raise ValueError("normalize=True needs norm_state here")
        missing = set(_norm_keys(cfg)) - set(norm_state)
        if missing:
            raise ValueError(f"norm_state lacks statistics for {sorted(missing)}")
        transforms.append(MaskedObservationNorm({k: norm_state[k] for k in _norm_keys(cfg)}))
    if bookkeeping:
        transforms += [InitTracker(), StepCounter(), RewardSum()]
        transforms += [p.clone() for p in policy_primers]
    return TransformedEnv(DMControlWrapper(dm_env), Compose(*transforms))


def _worker(cfg, seed, norm_state, policy_primers, dm_env_factory, normalize) -> TransformedEnv:
    """Body of one batched-env worker (module level so it pickles)."""
    torch.set_num_threads(1)
    return _build_single(cfg, seed, norm_state, policy_primers, dm_env_factory, normalize=normalize)


def estimate_normalizer_state(
    cfg: EnvConfig, dm_env_factory: DmEnvFactory | None = None, num_steps: int | None = None
) -> dict[str, dict[str, torch.Tensor]]:
    """Estimate the observation statistics once, from a random-policy rollout of its own env.

    The env has the same macro-action/ablation pipeline as ``cfg`` and seed ``cfg.seed +
    NORM_SEED_OFFSET``; the uniform random actions come from a forked, seeded torch RNG (the caller's RNG
    state is untouched). Returns ``{key: {"loc": float32 tensor, "scale": float32 tensor}}`` for the
    policy-visible ``tactile`` (per channel, over the valid rows of decisions: padding and reset
    placeholders excluded) and ``position`` (per dim, all entries).
    """
    steps = cfg.norm_steps if num_steps is None else num_steps
    keys = _norm_keys(cfg)
    if not keys:
        return {}
    env = _build_single(
        cfg, cfg.seed + NORM_SEED_OFFSET, None, (), dm_env_factory, normalize=False, bookkeeping=False
    )
    try:
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed + NORM_SEED_OFFSET)
            data = env.rollout(steps, break_when_any_done=False)
    finally:
        env.close()
    # root entries: reset observations and every decision's result except the very last. Tactile statistics
    # come from decisions only (macro_steps > 0): a reset's tactile is a placeholder (the simulator returns
    # zeros before the first move), not a sensor reading; position statistics use every entry.
    stats = {}
    if S.POSITION in keys:
        stats.update(estimate_norm_stats(data, [S.POSITION]))
    if S.TACTILE in keys:
        decided = data[data.get(MACRO_STEPS).reshape(-1) > 0]
        stats.update(estimate_norm_stats(decided, [S.TACTILE]))
    return {k: stats[k] for k in keys}


def make_env(
    cfg: EnvConfig,
    policy_primers: Sequence[Transform] = (),
    norm_state: dict | None = None,
    dm_env_factory: DmEnvFactory | None = None,
) -> EnvBase:
    """Build the TorchRL velcro env described by ``cfg`` (pipeline in the module docstring).

    Args:
        cfg: the env configuration.
        policy_primers: transforms appended last in every worker, typically the recurrent-state primers
            (``lstm.make_tensordict_primer()``); they are cloned, so the same objects can be reused.
        norm_state: observation statistics (from :func:`normalizer_state` of a training env / a
            checkpoint). ``None`` with ``cfg.normalize`` estimates them with
            :func:`estimate_normalizer_state`. Either way they are frozen.
        dm_env_factory: ``factory(seed) -> control.Environment`` replacing ``velcro_rl.envs.load`` (tests,
            fakes, custom geometries). Must be picklable for ``num_workers > 1``.

    Returns:
        A ``TransformedEnv`` (``num_workers == 1``) or a ``ParallelEnv`` of ``num_workers`` workers, worker
        ``i`` seeded ``cfg.seed + i``. :func:`normalizer_state` works on both.
    """
    if cfg.normalize and norm_state is None:
        norm_state = estimate_normalizer_state(cfg, dm_env_factory)
    if not cfg.normalize:
        norm_state = None
    if cfg.num_workers == 1:
        env = _build_single(cfg, cfg.seed, norm_state, policy_primers, dm_env_factory, normalize=cfg.normalize)
    else:
        env = _parallel(cfg, norm_state, policy_primers, [dm_env_factory] * cfg.num_workers)
    _remember_norm_state(env, norm_state)
    return env


def _parallel(cfg, norm_state, policy_primers, factories) -> ParallelEnv:
    fns = [
        functools.partial(_worker, cfg, cfg.seed + i, norm_state, tuple(policy_primers), factories[i], cfg.normalize)
        for i in range(cfg.num_workers)
    ]
    # num_threads: leave the caller's thread count alone (ParallelEnv would raise it to workers + 1)
    # metadata_from_workers: specs come from the workers, no extra simulator is built in this process
    return ParallelEnv(
        cfg.num_workers, fns, num_threads=torch.get_num_threads(), num_sub_threads=1, metadata_from_workers=True
    )


def _remember_norm_state(env: EnvBase, norm_state: dict | None) -> None:
    state = None if norm_state is None else {k: {n: t.clone() for n, t in v.items()} for k, v in norm_state.items()}
    env.__dict__["_velcro_norm_state"] = state


def find_transform(env: EnvBase, kind: type[Transform]) -> Transform | None:
    """The first transform of type ``kind`` in the pipeline of ``env`` (``None`` if it has none)."""
    if not isinstance(env, TransformedEnv):
        return None
    transform = env.transform
    for t in transform if isinstance(transform, Compose) else [transform]:
        if isinstance(t, kind):
            return t
    return None


def normalizer_state(env: EnvBase) -> dict[str, dict[str, torch.Tensor]] | None:
    """The frozen observation statistics of an env built here (``None`` when ``normalize=False``).

    Save it in checkpoints and pass it back as ``make_env(..., norm_state=...)`` /
    ``make_eval_env(..., norm_state=...)``.
    """
    norm = find_transform(env, MaskedObservationNorm)
    if norm is not None:
        return norm.state()
    if "_velcro_norm_state" in env.__dict__:
        state = env.__dict__["_velcro_norm_state"]
        return None if state is None else {k: {n: t.clone() for n, t in v.items()} for k, v in state.items()}
    raise ValueError("env was not built by velcro_rl.envs.torchrl_env.make_env")


# ---------------------------------------------------------------------------------------- evaluation


class GeometryCycleEnvironment(control.Environment):
    """A ``control.Environment`` that plays a fixed list of geometries, one per episode, in order.

    The first episode uses ``items[0]``; every later reset that follows at least one step (including
    dm_control's auto-reset on the ``step`` after a last step) loads the next geometry, wrapping around at the
    end. A reset with no step since the previous one (``set_seed``, a spec check, a double reset) replays the
    current geometry instead of skipping it. Each observation carries ``geometry_index`` (int64 ``[1]``, the
    geometry's index in the full evaluation list) so results can always be matched to geometries.

    Args:
        items: ``(geometry_index, geometry, seed)`` triples.
        loader: ``loader(geometry, seed) -> control.Environment`` (default: ``velcro_rl.envs.load``).
    """

    def __init__(self, items: Sequence[tuple[int, Any, int | None]], loader: Callable[[Any, int | None], control.Environment]):
        # control.Environment.__init__ is not called: every dm_env call goes to the current inner env.
        if not items:
            raise ValueError("no geometries")
        self._cycle_items = list(items)
        self._cycle_loader = loader
        self._cycle_pos = 0
        self._cycle_stepped = False
        self._adopt(0)

    def _adopt(self, pos: int) -> None:
        _, geometry, seed = self._cycle_items[pos]
        inner = self._cycle_loader(geometry, seed)
        if not isinstance(inner, control.Environment):
            raise TypeError("loader must return a dm_control control.Environment")
        self._cycle_inner = inner

    def __getattr__(self, name: str):
        """Everything else (``task``, ``physics``, ``_reset_next_step``, ...) is the current inner env's."""
        inner = self.__dict__.get("_cycle_inner")
        if inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    @property
    def physics(self):
        return self._cycle_inner.physics

    @property
    def task(self):
        return self._cycle_inner.task

    @property
    def geometry_index(self) -> int:
        """Index (in the full evaluation list) of the geometry of the current episode."""
        return int(self._cycle_items[self._cycle_pos][0])

    def _tag(self, timestep):
        timestep.observation[GEOMETRY_INDEX] = np.array([self.geometry_index], dtype=np.int64)
        return timestep

    def reset(self):
        """Load the next geometry (if the current one was played) and start its episode."""
        if self._cycle_stepped:
            self._cycle_pos = (self._cycle_pos + 1) % len(self._cycle_items)
            self._adopt(self._cycle_pos)
        self._cycle_stepped = False
        return self._tag(self._cycle_inner.reset())

    def step(self, action):
        """The inner env's step; the auto-reset after a last step goes through :meth:`reset`."""
        if self._cycle_inner._reset_next_step:
            return self.reset()
        self._cycle_stepped = True
        return self._tag(self._cycle_inner.step(action))

    def action_spec(self):
        return self._cycle_inner.action_spec()

    def close(self) -> None:
        self._cycle_inner.close()

    def observation_spec(self):
        """The inner spec plus ``geometry_index``."""
        from dm_env import specs

        out = self._cycle_inner.observation_spec()
        out = type(out)(out)
        out[GEOMETRY_INDEX] = specs.Array((1,), "int64", name=GEOMETRY_INDEX)
        return out


def _load_geometry(cfg: EnvConfig, geometry, seed) -> control.Environment:
    return make_dm_env(dataclasses.replace(cfg, name=geometry), seed)


def _cycle_factory(items, loader, seed) -> GeometryCycleEnvironment:
    return GeometryCycleEnvironment(items, loader)


def make_eval_env(
    cfg: EnvConfig,
    geometries: Sequence[Any],
    norm_state: dict | None = None,
    policy_primers: Sequence[Transform] = (),
    geometry_loader: Callable[[Any, int | None], control.Environment] | None = None,
) -> EnvBase:
    """An env that plays the fixed evaluation set ``geometries`` (one episode each), with frozen statistics.

    Worker ``w`` of ``cfg.num_workers`` plays ``geometries[w::num_workers]`` in order; geometry ``j`` is
    loaded with seed ``cfg.seed + j``. Run ``ceil(len(geometries) / num_workers)`` episodes per worker
    (the lists wrap around after that) and use ``geometry_index`` to attribute results.

    Args:
        cfg: env configuration (``cfg.name`` is ignored: each geometry is loaded instead).
        geometries: anything ``velcro_rl.envs.load`` (or ``geometry_loader``) accepts, e.g. ``Geometry``s.
        norm_state: the training env's statistics; required when ``cfg.normalize`` (evaluation must not
            estimate its own).
        policy_primers: as in :func:`make_env`.
        geometry_loader: ``loader(geometry, seed) -> control.Environment``; picklable for several workers.
    """
    if cfg.normalize and norm_state is None:
        raise ValueError("make_eval_env needs the training env's norm_state when cfg.normalize=True")
    geometries = list(geometries)
    workers = min(cfg.num_workers, len(geometries))
    loader = geometry_loader if geometry_loader is not None else functools.partial(_load_geometry, cfg)
    factories = []
    for w in range(workers):
        items = [(j, geometries[j], cfg.seed + j) for j in range(w, len(geometries), workers)]
        factories.append(functools.partial(_cycle_factory, items, loader))
    cfg = dataclasses.replace(cfg, num_workers=workers)
    if workers == 1:
        env = _build_single(cfg, None, norm_state, policy_primers, factories[0], normalize=cfg.normalize)
    else:
        env = _parallel(cfg, norm_state, policy_primers, factories)
    _remember_norm_state(env, norm_state if cfg.normalize else None)
    return env

