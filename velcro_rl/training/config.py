"""The training application's structured config (``train_schema`` in Hydra's ConfigStore).

The component configs (environment, Q-network, exploration, loss, replay) are the dataclasses their
own packages define; this module only composes them with the application's settings (optimiser,
loop budget, evaluation, checkpoints, logger). Because every node is typed, a misspelt key or a
value of the wrong type fails when Hydra composes the config, naming the key, e.g.::

    $ python -m velcro_rl.train optim.lrr=1e-3
    Could not override 'optim.lrr'. ... Key 'lrr' not in 'OptimConfig'

The YAML tree under ``conf/`` holds the groups (env, agent, obs, logger, experiment); the schema here
is registered as ``train_schema``, the first entry of ``conf/train.yaml`` (the evaluation app's is
:mod:`velcro_rl.evaluation.config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from velcro_rl.audio.reward import REWARD_SOURCES, RewardConfig
from velcro_rl.envs.torchrl_env import EnvConfig
from velcro_rl.evaluation.config import BASELINE_AGENTS, LEARNED_AGENTS, AgentConfig
from velcro_rl.modules.config import ExplorationConfig
from velcro_rl.objectives import DQNConfig
from velcro_rl.training.demonstrations import DemoConfig
from velcro_rl.training.replay import ReplayConfig

OPTIMIZERS = ("rmsprop", "adam", "sgd")


@dataclass
class OptimConfig:
    """Optimiser of the Q-network (RMSProp by default, as the paper).

    Attributes:
        name: ``rmsprop``, ``adam`` or ``sgd``.
        lr: learning rate (paper 2e-5, authors' code 5e-4).
        alpha: RMSProp smoothing constant.
        eps: denominator epsilon (RMSProp, Adam).
        momentum: RMSProp / SGD momentum.
        weight_decay: L2 penalty.
        max_grad_norm: gradient-norm clip (``None`` disables it).
    """

    name: str = "rmsprop"
    lr: float = 5e-4
    alpha: float = 0.95
    eps: float = 1e-5
    momentum: float = 0.0
    weight_decay: float = 0.0
    max_grad_norm: Optional[float] = 10.0


@dataclass
class LoopConfig:
    """Budget and cadence of the training loop. The run stops at the first budget reached.

    Attributes:
        total_frames: decisions (one per transition) to collect; ``None`` = no frame budget.
        total_episodes: completed training episodes; ``None`` = no episode budget.
        max_minutes: wall-clock budget of training (summed over resumes); ``None`` = none.
        frames_per_batch: decisions per collector batch (all workers together).
        init_random_frames: decisions collected with uniformly random actions first.
        learning_starts: no gradient step before the replay holds this many decisions.
        updates_per_batch: gradient steps after each collector batch.
        async_collection: collect in a worker process while this one updates (2 cores: about
            twice the throughput when updates and collection cost the same); the policy lags the
            learner by one batch.
        progress: show a tqdm progress bar.
        worker_timeout_s: with ``async_collection``, the longest the loop waits on the collector
            worker (a batch or the weight handshake) before declaring it hung and stopping with a
            checkpoint; a dead worker is noticed within a second either way.
        worker_startup_timeout_s: the same for the first batch (the worker builds its environment).
        skip_nonfinite: an update whose loss, gradient norm or Q-values are not finite is skipped
            (nothing reaches the weights or the optimiser state) and counted in ``train/skipped_updates``;
            after this many in a row the run stops with a checkpoint (0: never stop).
    """

    total_frames: Optional[int] = 200_000
    total_episodes: Optional[int] = None
    max_minutes: Optional[float] = 60.0
    frames_per_batch: int = 50
    init_random_frames: int = 0
    learning_starts: int = 500
    updates_per_batch: int = 8
    async_collection: bool = False
    progress: bool = True
    worker_timeout_s: float = 45.0
    worker_startup_timeout_s: float = 300.0
    skip_nonfinite: int = 100


@dataclass
class ValidationConfig:
    """Periodic greedy evaluation on a fixed validation set of geometries (never the test sets).

    The validation geometries are drawn from the training environment's distribution with the
    seeds ``seed, seed + 1, ...`` (disjoint from the test sets' seeds).

    Attributes:
        every_frames: evaluate every this many collected decisions (0 disables periodic evaluation).
        episodes: size of the validation set.
        seed: first seed of the validation set.
        at_end: evaluate once more when training stops.
        video: record the first validation episode of each validation as an MP4 in
            ``<run_dir>/videos`` and log it to W&B (``eval/<env>/video``); needs ``MUJOCO_GL=egl``
            headless.
        envs: named environments to validate on (``episodes`` each, from their distributions with
            the validation seeds, never the test sets); default: the training environment. Metrics
            are ``eval/<env>/<metric>`` (``eval/case2/eta``), e.g. ``eval.envs=[case1,case2,case3]``
            for a Table I run trained on ``env=train``.
    """

    every_frames: int = 5_000
    episodes: int = 10
    seed: int = 900_000
    at_end: bool = True
    video: bool = False
    envs: Optional[List[str]] = None


COLLECTOR_BACKENDS = ("local", "ray")


@dataclass
class CollectorConfig:
    """Where the training episodes are collected (config group ``collector``).

    Attributes:
        backend: ``"local"`` (this process, or one worker process with ``train.async_collection``) or
            ``"ray"`` (TorchRL's Ray collector: ``num_collectors`` remote environment workers on a Ray
            cluster, asynchronous, feeding this training loop; needs ``pip install velcro-rl[ray]``).
        num_collectors: collector workers, each with one env and its own env seed: Ray's remote
            workers, or the local worker processes of ``train.async_collection``.
        ray_address: Ray: an existing cluster (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``);
            ``None`` starts a local cluster for the run and stops it at the end.
        ray_num_cpus: Ray: CPUs of the local cluster (default ``num_collectors``).
        ray_memory_gb: Ray: memory each remote worker asks for.
    """

    backend: str = "local"
    num_collectors: int = 1
    ray_address: Optional[str] = None
    ray_num_cpus: Optional[int] = None
    ray_memory_gb: float = 1.0

    def __post_init__(self) -> None:
        if self.backend not in COLLECTOR_BACKENDS:
            raise ValueError(f"collector.backend must be one of {COLLECTOR_BACKENDS}, got {self.backend!r}")
        if self.num_collectors < 1:
            raise ValueError("collector.num_collectors must be at least 1")


@dataclass
class CheckpointConfig:
    """When and what to checkpoint (always at the end of a run as well).

    Attributes:
        every_frames: checkpoint every this many collected decisions (0: only at the end).
        every_minutes: also checkpoint when this much wall time passed since the last one.
        keep: complete checkpoints kept in ``<run_dir>/checkpoints``.
        save_replay: include the replay buffer (needed for an exact resume).
        keep_best: also keep the best validated policy so far in ``<run_dir>/best`` (a checkpoint
            without the replay), scored by the mean validation success over ``eval.envs``.
    """

    every_frames: int = 5_000
    every_minutes: Optional[float] = 10.0
    keep: int = 2
    save_replay: bool = True
    keep_best: bool = True


@dataclass
class LoggerConfig:
    """Metrics backend: ``wandb`` (offline by default), ``csv``, ``tensorboard`` or ``none``."""

    backend: str = "wandb"
    project: str = "velcro-rl"
    offline: bool = True
    entity: Optional[str] = None
    group: Optional[str] = None
    tags: List[str] = field(default_factory=list)


@dataclass
class TrainConfig:
    """The training application (``python -m velcro_rl.train``).

    Attributes:
        seed: seeds torch, numpy, python and the environment.
        tau: the multi-step agent's maximum primitives per decision (1, 2, 4, 8 in the paper);
            ``conf/train.yaml`` sets ``env.tau: ${tau}``, singlestep and reactive set ``env.tau: 1``.
        device: torch device of the networks and updates.
        resume: a run directory (or checkpoint) to continue; its saved config is used, with this
            invocation's leaf overrides (e.g. ``train.max_minutes=120``) applied on top. The original
            command line may be repeated: group selections equal to the run's own pass, a changed one
            is refused.
        resume_fallback: when the newest checkpoint is corrupt or incomplete, resume from the newest
            older one that is intact (with a warning) instead of stopping with an error.
        run_dir: where checkpoints/logs go; default: Hydra's output directory.
        exp_name: run name on dashboards; default: derived from agent, obs, tau and env.
        env_factory: ``"module:function"`` building the dm_control environment
            (``factory(seed, **task_kwargs)``); default: the velcro simulator. Used by tests.
        reward: where the training reward comes from (group ``reward``: ``simulator`` or ``audio``,
            :class:`~velcro_rl.audio.reward.RewardConfig`).
    """

    seed: int = 0
    tau: int = 8
    device: str = "cpu"
    resume: Optional[str] = None
    resume_fallback: bool = False
    run_dir: Optional[str] = None
    exp_name: Optional[str] = None
    env_factory: Optional[str] = None
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    loss: DQNConfig = field(default_factory=DQNConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    demo: DemoConfig = field(default_factory=DemoConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: LoopConfig = field(default_factory=LoopConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    eval: ValidationConfig = field(default_factory=ValidationConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)


def register_configs() -> None:
    """Register :class:`TrainConfig` as ``train_schema`` in Hydra's ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)


def validate_train_config(cfg: DictConfig | TrainConfig) -> None:
    """Cross-field checks Hydra's typing cannot express; raises ``ValueError`` naming the key."""
    name = cfg.agent.name
    if name in BASELINE_AGENTS:
        raise ValueError(
            f"agent={name} is a scripted baseline: it has nothing to train; evaluate it with "
            f"`python -m velcro_rl.evaluate agent={name} case=1`"
        )
    if name not in LEARNED_AGENTS:
        raise ValueError(f"agent.name must be one of {LEARNED_AGENTS + BASELINE_AGENTS}, got {name!r}")
    if int(cfg.env.tau) < 1:
        raise ValueError(f"tau must be >= 1, got {cfg.env.tau}")
    if name in ("singlestep", "reactive") and int(cfg.env.tau) != 1:
        raise ValueError(f"agent={name} needs env.tau=1, got {cfg.env.tau}")
    if name == "reactive" and cfg.agent.qnet.recurrent:
        raise ValueError("agent=reactive needs agent.qnet.recurrent=false")
    obs = cfg.env.obs
    want_tactile, want_position = obs != "no_force", obs != "no_position"
    if bool(cfg.agent.qnet.use_tactile) != want_tactile or bool(cfg.agent.qnet.use_position) != want_position:
        raise ValueError(
            f"env.obs={obs} disagrees with agent.qnet.use_tactile={cfg.agent.qnet.use_tactile} / "
            f"use_position={cfg.agent.qnet.use_position}: select the ablation with the obs group (obs={obs})"
        )
    if cfg.optim.name not in OPTIMIZERS:
        raise ValueError(f"optim.name must be one of {OPTIMIZERS}, got {cfg.optim.name!r}")
    if cfg.train.frames_per_batch <= 0:
        raise ValueError("train.frames_per_batch must be positive")
    if cfg.train.worker_timeout_s <= 0 or cfg.train.worker_startup_timeout_s <= 0:
        raise ValueError("train.worker_timeout_s and train.worker_startup_timeout_s must be positive")
    if cfg.train.skip_nonfinite < 0:
        raise ValueError("train.skip_nonfinite must be >= 0")
    if cfg.train.total_frames is None and cfg.train.total_episodes is None and cfg.train.max_minutes is None:
        raise ValueError("set at least one budget: train.total_frames, train.total_episodes or train.max_minutes")
    if cfg.reward.source not in REWARD_SOURCES:
        raise ValueError(f"reward.source must be one of {REWARD_SOURCES}, got {cfg.reward.source!r}")
    if cfg.logger.backend not in ("wandb", "csv", "tensorboard", "none"):
        raise ValueError(f"logger.backend must be wandb, csv, tensorboard or none, got {cfg.logger.backend!r}")


register_configs()
