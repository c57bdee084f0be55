"""Which agent, and the evaluation application's schema (``evaluate_schema`` in Hydra's ConfigStore).

:class:`AgentConfig` names a learned Q-network or a scripted baseline; training composes it too
(:class:`velcro_rl.training.config.TrainConfig`). :class:`EvaluateConfig` is ``conf/evaluate.yaml``'s
typed schema: a misspelt key fails when Hydra composes the config, naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from hydra.core.config_store import ConfigStore

from velcro_rl.envs.torchrl_env import EnvConfig
from velcro_rl.modules.config import QNetConfig

LEARNED_AGENTS = ("multistep", "singlestep", "reactive")
BASELINE_AGENTS = ("geom_greedy", "open_loop", "tactile_greedy", "vision_greedy")
ESTIMATOR_AGENTS = ("tactile_greedy", "vision_greedy")
"""Baselines whose ``checkpoint=`` is an estimator file (default: the shipped one under ``pretrained/``)."""


@dataclass
class AgentConfig:
    """Which agent: a learned Q-network (``multistep``, ``singlestep``, ``reactive``) or a scripted
    baseline (``geom_greedy``, ``open_loop``; evaluation only).

    ``multistep`` is the recurrent Q-network with ``env.tau`` from the top-level ``tau``;
    ``singlestep`` the same network with ``tau = 1``; ``reactive`` has no LSTM (``tau = 1``).
    """

    name: str = "multistep"
    qnet: QNetConfig = field(default_factory=QNetConfig)


@dataclass
class EvaluateConfig:
    """The evaluation application (``python -m velcro_rl.evaluate``).

    Give either ``checkpoint=<run dir or checkpoint dir>`` (a learned agent; its saved env and
    agent config are used) or ``agent=geom_greedy|open_loop|tactile_greedy|vision_greedy`` (a baseline on the raw
    dm_control env built from ``env``).

    Attributes:
        checkpoint: run directory / checkpoint of a trained agent; with ``agent=tactile_greedy`` or
            ``agent=vision_greedy`` the estimator file (default: the shipped
            ``pretrained/tactile_estimator.pt`` / ``pretrained/vision_estimator.pt``).
        case: test case (1, 2 or 3): ``velcro_rl.envs.test_set(case)``.
        geometries: instead of a test case, a JSON file of explicit geometries: a list of objects with
            the fields of :class:`velcro_rl.envs.Geometry` (``kind``, ``offset``, ``euler``, ``radius``);
            a bad entry is refused naming its index and field. The report's ``case`` is then null.
        episodes: evaluate the first N geometries of the set (``None``: all).
        workers: parallel worker processes.
        output: JSON file to write; default ``<run_dir>/eval/case<case>.json`` for a checkpoint,
            else ``<hydra output dir>/eval_<agent>_case<case>.json``.
        seed: seed of the baselines' randomness (open loop's direction) and of the env.
        env_factory: as :attr:`TrainConfig.env_factory`, but ``factory(geometry, seed=...)``.
        progress: show a progress bar.
        video: record the first N episodes as MP4 files (scene beside the fingertip force; needs
            ``MUJOCO_GL=egl`` on a headless machine).
        video_dir: where the videos go; default ``<run_dir>/videos`` for a checkpoint, else
            ``videos/`` in the app's output directory.
    """

    checkpoint: Optional[str] = None
    agent: Optional[AgentConfig] = None
    env: EnvConfig = field(default_factory=EnvConfig)
    case: int = 1
    geometries: Optional[str] = None
    episodes: Optional[int] = None
    workers: int = 1
    output: Optional[str] = None
    seed: int = 0
    env_factory: Optional[str] = None
    progress: bool = True
    video: int = 0
    video_dir: Optional[str] = None


def register_configs() -> None:
    """Register :class:`EvaluateConfig` as ``evaluate_schema`` in Hydra's ConfigStore."""
    ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


register_configs()
