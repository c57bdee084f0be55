"""``reward=audio``: the training config's reward source and the env loader that applies it.

``RewardConfig`` is the training config's ``reward`` node (``conf/reward/simulator.yaml``, ``audio.yaml``).
With ``source: audio`` the trainer calls :func:`reward_loader`, which makes sure a fitted estimator
exists (``reward.estimator``, or ``<run dir>/audio_estimator.json``, fitted once per run on one GeomGreedy
peel of the training distribution and saved there; a resumed run finds it) and wraps the training
env loader: every training env is built with ``microphone=True`` and returned as an
:class:`~velcro_rl.audio.env.AudioRewardEnvironment`. Validation and evaluation keep the simulator's reward.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from pathlib import Path
from typing import Any

from velcro_rl.audio.env import AudioRewardEnvironment
from velcro_rl.audio.estimator import AudioRewardEstimator

log = logging.getLogger("velcro_rl.audio")

REWARD_SOURCES = ("simulator", "audio")
ESTIMATOR_FILE = "audio_estimator.json"
"""The run directory's fitted estimator (``reward=audio`` without ``reward.estimator``)."""


@dataclasses.dataclass
class RewardConfig:
    """Where the training reward comes from (config group ``reward``).

    Attributes:
        source: ``"simulator"`` (the simulator's count of hooks broken) or ``"audio"`` (estimated from the
            simulated sound by an :class:`~velcro_rl.audio.AudioRewardEstimator`).
        estimator: audio: a saved estimator (``AudioRewardEstimator.save``); None: fit one on a
            reference peel at the run's start and save it as ``<run dir>/audio_estimator.json``.
        audio_noise: audio: the microphone's room-noise level (``TaskParams.audio_noise``); None: its
            default (0.1).
        reference_seed: audio: the env seed of the reference peel (a draw from the training env's
            distribution, peeled by GeomGreedy).
    """

    source: str = "simulator"
    estimator: str | None = None
    audio_noise: float | None = None
    reference_seed: int = 12345

    def __post_init__(self) -> None:
        if self.source not in REWARD_SOURCES:
            raise ValueError(f"reward.source must be one of {REWARD_SOURCES}, got {self.source!r}")


def microphone_kwargs(cfg: RewardConfig) -> dict[str, Any]:
    """The task parameters an audio-reward env is built with."""
    kwargs: dict[str, Any] = {"microphone": True}
    if cfg.audio_noise is not None:
        kwargs["audio_noise"] = float(cfg.audio_noise)
    return kwargs


def prepare_estimator(cfg: RewardConfig, loader, env_name, task_kwargs: dict, run_dir: str | Path) -> Path:
    """The path of the estimator a ``reward=audio`` run uses, fitted and saved first if needed.

    ``cfg.estimator`` must exist and load; else ``<run_dir>/audio_estimator.json`` is used if present
    (a resumed run), or fitted on one GeomGreedy peel of ``loader(env_name, seed=cfg.reference_seed,
    privileged=True, microphone=True, ...)`` with the run's task parameters (the reference peel runs
    to its own end: the training episodes' ``max_actions`` does not cut it).
    """
    if cfg.estimator:
        path = Path(cfg.estimator)
        AudioRewardEstimator.load(path)  # a missing or corrupt file fails here, naming it
        return path
    path = Path(run_dir) / ESTIMATOR_FILE
    if path.exists():
        AudioRewardEstimator.load(path)
        return path
    kwargs = {k: v for k, v in dict(task_kwargs).items() if k != "max_actions"}
    kwargs.update(microphone_kwargs(cfg), privileged=True)
    env = loader(env_name, seed=int(cfg.reference_seed), **kwargs)
    mic = getattr(env.task, "microphone", None)
    if mic is None:
        raise ValueError(f"reward=audio: the env loader built {env_name!r} without a microphone (microphone=True "
                         "ignored?); the audio reward needs the simulator's sound")
    estimator = AudioRewardEstimator(sample_rate=mic.sample_rate, action_duration=mic.action_duration)
    estimator.fit_reference(env, seed=int(cfg.reference_seed))
    estimator.save(path)
    log.info("fitted the audio reward estimator on a reference peel (%s): %s", estimator.info, path)
    return path


@functools.lru_cache(maxsize=4)
def _estimator(path: str, mtime: float) -> AudioRewardEstimator:
    return AudioRewardEstimator.load(path)


def _load_audio_env(loader, estimator_path: str, extra: dict, name_or_geometry, seed=None, **kwargs):
    env = loader(name_or_geometry, seed=seed, **{**kwargs, **extra})
    return AudioRewardEnvironment(env, _estimator(estimator_path, Path(estimator_path).stat().st_mtime))


def audio_reward_loader(loader, estimator_path: str | Path, cfg: RewardConfig | None = None):
    """``loader`` (``loader(name_or_geometry, seed=None, **task_kwargs)``) whose envs have a microphone and
    the estimated reward (:class:`AudioRewardEnvironment`); a module-level partial, so it pickles into
    collector worker processes (each loads the estimator from ``estimator_path`` once)."""
    return functools.partial(_load_audio_env, loader, str(estimator_path), microphone_kwargs(cfg or RewardConfig()))


def reward_loader(cfg: RewardConfig, loader, env_name, task_kwargs: dict, run_dir: str | Path):
    """The training env loader for ``cfg``: ``loader`` itself for the true reward; for ``audio``, the
    estimator made ready (:func:`prepare_estimator`) and :func:`audio_reward_loader`."""
    if cfg.source == "simulator":
        return loader
    if cfg.source != "audio":
        raise ValueError(f"reward.source must be one of {REWARD_SOURCES}, got {cfg.source!r}")
    path = prepare_estimator(cfg, loader, env_name, task_kwargs, run_dir)
    return audio_reward_loader(loader, path, cfg)
