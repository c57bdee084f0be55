"""Training application: ``python -m velcro_rl.train`` (console script ``velcro-train``).

Examples::

    python -m velcro_rl.train                                   # default: multi-step DRQN, case 1, <= 60 min
    python -m velcro_rl.train experiment=smoke logger=csv       # a complete run in a few minutes
    python -m velcro_rl.train -m agent=multistep,singlestep obs=full,no_force,no_position   # Table I sweep
    python -m velcro_rl.train -m tau=1,2,4,8                    # Table II (tau ablation)
    python -m velcro_rl.train resume=outputs/2026-12-12/01-02-03 train.max_minutes=120

Pipeline: ``make_env`` (with the Q-network's state primer) -> :class:`torchrl.collectors.Collector`
(one transition per decision, epsilon-greedy) -> sequence replay -> double-DQN updates (RMSProp) ->
periodic greedy validation on fixed geometries -> metrics (``train/``, ``eval/``, ``time/``) through
a TorchRL logger -> atomic checkpoints in ``<run_dir>/checkpoints``.

The run directory also holds ``config.yaml`` (resolved config), ``events.jsonl`` (checkpoints,
resumes, validations) and ``summary.json`` (final counters and last validation).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from velcro_rl import checkpoint as ckpt_lib
from velcro_rl import run_control
from velcro_rl.config import (
    TrainConfig,
    to_dataclass,
    validate_train_config,
)
from velcro_rl.envs.torchrl_env import EnvConfig
from velcro_rl.envs.transforms import WORKER_INDEX
from velcro_rl.metrics import flat_metrics, summarize

log = logging.getLogger("velcro_rl.train")

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
GROUPS = ("env", "agent", "obs", "tau", "logger", "collector", "experiment")
"""Config groups (their selection cannot change on resume)."""
POLICY_INTERMEDIATES = ("tactile_feature", "q_embedding", "q_memory", "action_value", "chosen_action_value")
"""Entries the Q-network writes during collection that the replay does not need."""
COUNTERS = (
    "frames",
    "primitive_steps",
    "episodes",
    "updates",
    "batches",
    "train_seconds",
    "restarts",
    "traj_offset",
    "max_traj_id",
    "last_eval_frames",
    "last_ckpt_frames",
    "skipped_updates",
)


# ------------------------------------------------------------------------------------------- config
def schema_config(cfg: DictConfig | dict | TrainConfig) -> DictConfig:
    """``cfg`` merged onto the typed :class:`TrainConfig` schema (wrong keys/types raise)."""
    base = OmegaConf.structured(TrainConfig)
    if isinstance(cfg, TrainConfig):
        return OmegaConf.merge(base, OmegaConf.structured(cfg))
    return OmegaConf.merge(base, cfg)


def group_selections(cfg: DictConfig, choices: dict | None = None) -> dict[str, Any]:
    """The config-group selections of a run: Hydra's ``choices`` where known, else read off ``cfg``.

    ``experiment`` cannot be read off a composed config: it is None unless Hydra recorded it.
    """
    derived = {"env": cfg.env.name if isinstance(cfg.env.name, str) else None, "agent": cfg.agent.name,
               "obs": cfg.env.obs, "tau": cfg.tau, "logger": cfg.logger.backend,
               "collector": cfg.collector.backend, "experiment": None}
    for key, value in (choices or {}).items():
        if key in derived and key != "tau" and value is not None:
            derived[key] = value
    return derived


def apply_leaf_overrides(cfg: DictConfig, overrides: Sequence[str], saved_groups: dict | None = None) -> DictConfig:
    """Apply a resumed run's command line to its saved config.

    Leaf overrides (``train.max_minutes=120``) change the saved value. Group selections (``env=``,
    ``agent=``, ``obs=``, ``logger=``, ``experiment=``, ``tau=``) may be repeated from the original command
    line: one equal to the run's own selection (``saved_groups``, default: read off ``cfg``) passes, a
    different one raises ``ValueError`` naming the group and both values. So does a changed
    ``agent.qnet.*`` value: the checkpoint's weights fix the network.
    """
    known = group_selections(cfg) if saved_groups is None else {**group_selections(cfg), **saved_groups}
    cfg = cfg.copy()
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.lstrip("+~")
        if not sep or key in ("resume", "hydra") or key.startswith("hydra."):
            continue
        if key in GROUPS:
            requested, saved = _parse_value(value), known.get(key)
            if saved is None and key == "experiment":
                log.warning("the checkpoint does not record its experiment selection: assuming %s=%s", key, value)
                continue
            if str(requested) != str(saved):
                raise ValueError(
                    f"cannot change the config group {key!r} when resuming: the run was started with "
                    f"{key}={saved}, the command line asks for {key}={value}. Resume keeps the run's own "
                    "selections (repeat them or leave them out); only leaf values such as "
                    "train.max_minutes can change"
                )
            continue
        new_value = OmegaConf.create({"v": _parse_value(value)})["v"]
        if key.startswith("agent.qnet.") and OmegaConf.select(cfg, key) != new_value:
            # the saved weights fix the network: a different shape could not load them
            raise ValueError(
                f"cannot change {key} when resuming: the run's network was built with "
                f"{key}={OmegaConf.select(cfg, key)} and its checkpoint holds those weights; start a new run instead"
            )
        OmegaConf.update(cfg, key, new_value, merge=False)
    return schema_config(cfg)


def _parse_value(text: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def default_exp_name(cfg: DictConfig) -> str:
    """``<agent>-<obs>-tau<tau>-<env>-s<seed>``."""
    name = cfg.env.name if isinstance(cfg.env.name, str) else "geometry"
    return f"{cfg.agent.name}-{cfg.env.obs}-tau{cfg.env.tau}-{name}-s{cfg.seed}"


def run_tags(cfg: DictConfig) -> list[str]:
    """Dashboard tags of a run: ``agent:<name>``, ``obs:<ablation>``, ``tau:<k>``, ``env:<name>``."""
    env = cfg.env.name if isinstance(cfg.env.name, str) else "geometry"
    return [f"agent:{cfg.agent.name}", f"obs:{cfg.env.obs}", f"tau:{cfg.env.tau}", f"env:{env}"]


def _sweep_name() -> str | None:
    """In a Hydra multirun, the sweep folder's name (the W&B group of its runs); else None."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
        if hc.mode == RunMode.MULTIRUN:
            return "_".join(Path(hc.sweep.dir).parts[-2:])
    except Exception:  # noqa: BLE001 - not under Hydra
        pass
    return None


# ------------------------------------------------------------------------------------------ trainer
class Trainer:
    """One training run: builds every component from a config, runs the loop, checkpoints.

    Args:
        cfg: a :class:`TrainConfig`-shaped config (DictConfig, dict or dataclass).
        run_dir: where checkpoints and logs go (default: ``cfg.run_dir`` or the current directory).
        loader: a dm_control loader ``loader(name_or_geometry, seed=None, **kw)``; default from
            ``cfg.env_factory`` (else ``velcro_rl.envs.load``).
        overrides: when ``cfg.resume`` is set, the command line applied to the saved config (see
            :func:`apply_leaf_overrides`).
        groups: Hydra's config-group choices of this launch (saved with the checkpoints, so that a
            resume can tell a repeated selection from a changed one).
    """

    def __init__(self, cfg, run_dir: str | os.PathLike | None = None, loader=None, overrides: Sequence[str] = (),
                 groups: dict | None = None):
        cfg = schema_config(cfg)
        self.resume_state: dict | None = None
        self.resume_dir: Path | None = None
        if cfg.resume:
            state, ckpt_dir = ckpt_lib.load_checkpoint(cfg.resume, fallback=bool(cfg.resume_fallback))
            saved = schema_config(OmegaConf.create(state["config"]))
            saved.resume = None
            saved_groups = state.get("groups") or group_selections(saved)
            cfg = apply_leaf_overrides(saved, overrides, saved_groups)
            groups = saved_groups
            self.resume_state, self.resume_dir = state, ckpt_dir
            run_dir = ckpt_dir.parent.parent
        self.groups = group_selections(cfg, groups)
        validate_train_config(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir or cfg.run_dir or os.getcwd()).resolve()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        from velcro_rl.factories import resolve_loader

        self.loader = loader if loader is not None else resolve_loader(cfg.env_factory)
        self.device = torch.device(cfg.device)
        self.counters = {k: 0 for k in COUNTERS}
        self.counters["train_seconds"] = 0.0
        self.counters["max_traj_id"] = -1
        self.last_eval: dict | None = None
        self.stop_requested = False
        """Set (e.g. by a signal handler) to stop after the current iteration, with a checkpoint."""
        self.stop_signal: int | None = None
        """The signal that requested the stop, if any (the app exits with ``128 + signal``)."""
        self.stop_reason: str | None = None
        """Set when the run cannot go on (collector failure, diverging updates): checkpoint, exit 1."""
        self._nonfinite_in_row = 0
        self.watchdog: run_control.CollectorWatchdog | None = None
        self._built = False

    # ------------------------------------------------------------------ building
    def _dataclasses(self):
        c = self.cfg
        from velcro_rl.modules.config import ExplorationConfig, QNetConfig
        from velcro_rl.objectives import DQNConfig
        from velcro_rl.replay import ReplayConfig

        self.env_cfg: EnvConfig = to_dataclass(EnvConfig, c.env)
        if c.eval.envs:
            from velcro_rl.envs import names

            unknown = [e for e in c.eval.envs if e not in names()]
            if unknown:
                raise ValueError(f"eval.envs: unknown environment(s) {unknown}; choose from {names()}")
        self.qnet_cfg = to_dataclass(QNetConfig, c.agent.qnet)
        self.explore_cfg = to_dataclass(ExplorationConfig, c.exploration)
        self.loss_cfg = to_dataclass(DQNConfig, c.loss)
        self.replay_cfg = to_dataclass(ReplayConfig, c.replay)
        from velcro_rl.demonstrations import DemoConfig

        self.demo_cfg = to_dataclass(DemoConfig, c.demo)
        if self.loss_cfg.aux_boundary_weight > 0:
            # the auxiliary head regresses the simulator's boundary: the training env must report it
            # (privileged entries; the policy never reads them, evaluation envs do not get them)
            kwargs = {**self.env_cfg.task_kwargs, "privileged": True}
            self.env_cfg = dataclasses.replace(self.env_cfg, task_kwargs=kwargs)

    def build(self) -> None:
        """Construct env, networks, loss, replay, optimiser, logger and collector (and resume)."""
        from velcro_rl.envs.torchrl_env import make_env, normalizer_state
        from velcro_rl.factories import train_factory
        from velcro_rl.logging_utils import MetricLogger
        from velcro_rl.modules import build_exploration, build_q_network
        from velcro_rl.objectives import make_loss
        from velcro_rl.replay import make_replay_buffer

        c = self.cfg
        torch.manual_seed(c.seed)
        import random

        import numpy as np

        random.seed(c.seed)
        np.random.seed(c.seed)
        self._dataclasses()
        rs = self.resume_state

        self.qnet = build_q_network(self.qnet_cfg).to(self.device)
        self.explore_policy, self.schedule = build_exploration(self.qnet.policy, self.explore_cfg)
        self.loss_module, self.target_updater = make_loss(self.qnet, self.loss_cfg, expert_margin=self.demo_cfg.margin,
                                                          expert_weight=self.demo_cfg.margin_weight)
        self.loss_module.to(self.device)
        self.optimizer = make_optimizer(self.loss_module.parameters(), c.optim)
        self.replay = make_replay_buffer(self.replay_cfg)

        norm_state = rs["norm_state"] if rs is not None else None
        if rs is not None:
            self._load_state(rs)
        # Each (re)start seeds its env differently so a resumed run sees new geometries.
        env_cfg = dataclasses.replace(self.env_cfg, seed=self.env_cfg.seed + 7919 * self.counters["restarts"])
        primer = self.qnet.make_primer()
        primers = [primer] if primer is not None else []
        factory = train_factory(self.loader, self.env_cfg.name, self.env_cfg.task_kwargs)
        if self.qnet_cfg.symmetry == "c4" and env_cfg.normalize:
            norm_state = self._quarter_turn_norm_state(norm_state, env_cfg, factory)
        if c.train.async_collection or c.collector.backend == "ray":
            # The env lives in the collector's worker process(es); the statistics are fixed here first.
            from velcro_rl.envs.torchrl_env import estimate_normalizer_state

            if env_cfg.normalize and norm_state is None:
                norm_state = estimate_normalizer_state(env_cfg, factory)
            self.norm_state = norm_state if env_cfg.normalize else None
            self.env = None
            # one env per collector worker (collector.num_collectors), each with its own geometry stream
            self._env_fns = [
                functools.partial(_worker_env, dataclasses.replace(env_cfg, seed=env_cfg.seed + WORKER_SEED_STRIDE * i),
                                  primers, self.norm_state, factory,
                                  worker_index=i if c.collector.backend == "ray" else None)
                for i in range(int(c.collector.num_collectors))
            ]
        else:
            self.env = make_env(env_cfg, policy_primers=primers, norm_state=norm_state, dm_env_factory=factory)
            self.norm_state = normalizer_state(self.env)
        self.demos = self._record_demonstrations(env_cfg, primers) if self.demo_cfg.episodes else None
        if rs is not None:
            ckpt_lib.restore_rng_state(rs["rng"])

        run_id = rs.get("run_id") if rs is not None else None
        self.exp_name = c.exp_name or default_exp_name(c)
        self.logger = MetricLogger(
            c.logger.backend,
            self.run_dir,
            self.exp_name,
            run_id=run_id,
            resume_step=self.counters["frames"] if rs is not None else None,
            project=c.logger.project,
            offline=c.logger.offline,
            config=OmegaConf.to_container(c, resolve=True),
            entity=c.logger.entity,
            group=c.logger.group or _sweep_name(),
            tags=[*c.logger.tags, *run_tags(c)],
            job_type=self.exp_name.rsplit("-s", 1)[0],
        )
        self.run_id = self.logger.run_id
        self.logger.summarize_best([f"eval/{name}/eta" for name in self.validation_envs()])
        self.collector = self._make_collector()
        workers = [p.pid for p in self._worker_processes()]
        if workers:
            self._event("collector", worker_pids=workers)
        (self.run_dir / "config.yaml").write_text(OmegaConf.to_yaml(c, resolve=True))
        if rs is not None:
            self._event(
                "resume",
                checkpoint=str(self.resume_dir),
                **getattr(self, "resumed_replay", {"replay_size": 0, "replay_staged": 0}),
                **{k: self.counters[k] for k in ("frames", "episodes", "updates", "batches")},
            )
        self._built = True

    def _quarter_turn_norm_state(self, norm_state, env_cfg, factory) -> dict:
        """Statistics for a quarter-turn-averaged network: estimated here and made symmetric on a fresh
        run; on resume the checkpoint's, which must already be symmetric."""
        from velcro_rl.envs.torchrl_env import estimate_normalizer_state
        from velcro_rl.modules.symmetry import is_quarter_turn_symmetric, quarter_turn_norm_state

        if norm_state is None:
            return quarter_turn_norm_state(estimate_normalizer_state(env_cfg, factory))
        if not is_quarter_turn_symmetric(norm_state):
            raise ValueError(
                "agent.qnet.symmetry=c4 needs quarter-turn-symmetric normalisation statistics, and the "
                "checkpoint's are not (was it trained without the symmetry?)"
            )
        return norm_state

    def _record_demonstrations(self, env_cfg, primers):
        """The run's demonstrations (``demo.*``), recorded in this process through the agent's own env
        pipeline with the run's frozen statistics, on geometries of their own (``DEMO_SEED_OFFSET``).
        The same on every (re)start of a run: the seed does not depend on the restart count."""
        from velcro_rl.demonstrations import DEMO_SEED_OFFSET, collect_demonstrations, demonstration_summary
        from velcro_rl.envs.torchrl_env import make_env
        from velcro_rl.factories import train_factory

        d = self.demo_cfg
        kwargs = {**self.env_cfg.task_kwargs, "privileged": True}
        demo_env_cfg = dataclasses.replace(env_cfg, seed=self.env_cfg.seed + DEMO_SEED_OFFSET, task_kwargs=kwargs,
                                           num_workers=1)
        t0 = time.monotonic()
        env = make_env(demo_env_cfg, policy_primers=primers, norm_state=self.norm_state,
                       dm_env_factory=train_factory(self.loader, self.env_cfg.name, kwargs))
        try:
            demos = collect_demonstrations(env, d.episodes, d.demonstrator, seed=demo_env_cfg.seed,
                                           successful_only=d.successful_only,
                                           max_attempts=int(d.max_attempts_factor * d.episodes),
                                           progress=bool(self.cfg.train.progress))
        finally:
            env.close()
        summary = demonstration_summary(demos)
        self._event("demonstrations", seconds=time.monotonic() - t0, **summary)
        log.info("recorded %d demonstrations (%s, %d decisions) in %.0f s", len(demos), d.demonstrator,
                 summary["decisions"], time.monotonic() - t0)
        return demos

    def _make_collector(self):
        from torchrl.collectors import Collector
        from torchrl.envs.utils import ExplorationType

        t = self.cfg.train
        random_left = max(0, int(t.init_random_frames) - int(self.counters["frames"]))
        common = dict(
            frames_per_batch=int(t.frames_per_batch),
            total_frames=-1,
            init_random_frames=random_left or None,
            exploration_type=ExplorationType.RANDOM,
        )
        if self.cfg.collector.backend == "ray":
            return self._make_ray_collector(common)
        if t.async_collection:
            # Worker processes (collector.num_collectors, default 1) collect the next batches while this
            # process updates the network.
            fns = self._env_fns if len(self._env_fns) > 1 else self._env_fns[0]
            return Collector(fns, self.explore_policy, backend="process", num_collectors=len(self._env_fns),
                             sync=False, **common)
        return Collector(self.env, self.explore_policy, device=self.device, **common)

    def _make_ray_collector(self, common: dict):
        """TorchRL's Ray collector: ``collector.num_collectors`` remote env workers, asynchronous."""
        from velcro_rl.ray_collection import make_ray_collector

        collector, self._started_ray = make_ray_collector(self._env_fns, self.explore_policy, self.cfg.collector,
                                                          **common)
        return collector

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything but the replay buffer (saved as an extra) needed to resume exactly."""
        return {
            "format": 1,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "qnet": self.qnet.state_dict(),
            "loss": self.loss_module.state_dict(),
            "target_updater": {"counter": getattr(self.target_updater, "counter", None)},
            "optimizer": self.optimizer.state_dict(),
            "exploration": self.schedule.state_dict(),
            "norm_state": self.norm_state,
            "counters": dict(self.counters),
            "replay_size": len(self.replay),
            "replay_staged": int(getattr(self.replay, "num_staged", 0)),
            "rng": ckpt_lib.capture_rng_state(),
            "run_id": self.run_id,
            "exp_name": self.exp_name,
            "last_eval": self.last_eval,
            "groups": dict(self.groups),
        }

    def _load_state(self, s: dict) -> None:
        self.qnet.load_state_dict(s["qnet"])
        self.loss_module.load_state_dict(s["loss"])
        counter = (s.get("target_updater") or {}).get("counter")
        if counter is not None and hasattr(self.target_updater, "counter"):
            self.target_updater.counter = counter
        self.optimizer.load_state_dict(s["optimizer"])
        self.schedule.load_state_dict(s["exploration"])
        self.counters.update(s["counters"])
        self.counters["restarts"] = int(self.counters.get("restarts", 0)) + 1
        self.counters["traj_offset"] = int(self.counters["max_traj_id"]) + 1
        self.last_eval = s.get("last_eval")
        replay_dir = self.resume_dir / "replay"
        if replay_dir.exists():
            try:
                self.replay.loads(str(replay_dir), flush_staged=False)
            except Exception as err:  # noqa: BLE001
                raise ckpt_lib.CheckpointError(f"cannot read the replay buffer in {replay_dir}: {err}") from err
            got = (len(self.replay), int(self.replay.num_staged))
            want = (int(s["replay_size"]), int(s.get("replay_staged", 0)))
            if got != want:
                raise ckpt_lib.CheckpointError(
                    f"replay buffer in {replay_dir} holds {got[0]} stored + {got[1]} staged transitions, "
                    f"the checkpoint recorded {want[0]} + {want[1]}"
                )
            self.resumed_replay = {"replay_size": got[0], "replay_staged": got[1]}
            # The unfinished episodes of the killed collector will never continue: store them now.
            self.replay.flush()
        elif s["replay_size"]:
            log.warning("checkpoint has no replay buffer (checkpoint.save_replay=false): starting empty")

    def save(self) -> Path:
        """Write a checkpoint now (atomic)."""
        c = self.cfg.checkpoint
        self.counters["last_ckpt_frames"] = self.counters["frames"]
        extras = {"replay": lambda p: self.replay.dumps(str(p))} if c.save_replay else {}
        path = ckpt_lib.save_checkpoint(self.run_dir, self.counters["frames"], self.state_dict(), extras, keep=c.keep)
        self._last_ckpt_time = time.monotonic()
        self._event("checkpoint", path=str(path), replay_size=len(self.replay),
                    replay_staged=int(getattr(self.replay, "num_staged", 0)),
                    **{k: self.counters[k] for k in ("frames", "episodes", "updates", "batches")})
        return path

    def _event(self, kind: str, **data) -> None:
        with open(self.run_dir / "events.jsonl", "a") as f:
            f.write(json.dumps({"event": kind, "time": time.time(), **data}) + "\n")

    # ------------------------------------------------------------------ loop pieces
    def validation_envs(self) -> dict[str, Any]:
        """``{label: environment}`` of the validation set: ``eval.envs`` by name, default the training
        env (labelled ``geometry`` when it is a programmatic geometry rather than a name)."""
        envs = self.cfg.eval.envs
        if envs:
            return {str(e): str(e) for e in envs}
        name = self.env_cfg.name
        return {name if isinstance(name, str) else "geometry": name}

    def validate(self) -> dict:
        """Greedy episodes on the fixed validation set of every validation env.

        Logs ``eval/<env>/<metric>``; returns the :func:`summarize` dict of the first env (also kept
        as ``last_eval``, with every env's summary under ``last_eval["envs"]``).
        """
        v = self.cfg.eval
        t0 = time.monotonic()
        metrics, by_env, video_logged = {}, {}, []
        for i, (env_name, target) in enumerate(self.validation_envs().items()):
            summary, video = self._validate_one(target, record=bool(v.video) and i == 0)
            by_env[env_name] = summary
            metrics.update(flat_metrics(summary, prefix=f"eval/{env_name}/"))
            if video is not None and video.is_file():
                video_logged.append((f"eval/{env_name}/video", video))
        seconds = time.monotonic() - t0
        first_name = next(iter(by_env))
        summary = {**by_env[first_name], "seconds": seconds}
        self.counters["last_eval_frames"] = self.counters["frames"]
        self.last_eval = {"frames": self.counters["frames"], "env": first_name, **summary,
                          "envs": {k: dict(s_) for k, s_ in by_env.items()}}
        metrics["time/eval_seconds"] = seconds
        self.logger.log(metrics, step=self.counters["frames"], axes=self._axes())
        for name, video in video_logged:
            self.logger.log_video_file(name, video, step=self.counters["frames"])
        self._event("eval", frames=self.counters["frames"], **{k: summary[k] for k in ("eta", "G", "t_f", "episodes")},
                    envs={k: {m: s_[m] for m in ("eta", "G", "t_f")} for k, s_ in by_env.items()},
                    **({"video": str(video_logged[0][1])} if video_logged else {}))
        return summary

    def _validate_one(self, env_name, record: bool):
        """(summary, video path or None) of the validation episodes on one named env."""
        from velcro_rl.rollouts import run_qnet_episodes

        v = self.cfg.eval
        geometries = [env_name] * int(v.episodes)
        video = None
        if record and not getattr(self, "_video_failed", False):
            video = self.run_dir / "videos" / f"validation_{self.counters['frames']:012d}.mp4"
            title = f"{self.exp_name}  {self.counters['frames']} decisions"
        try:
            results = run_qnet_episodes(self.qnet, self.env_cfg, geometries, self.norm_state, self.loader,
                                        seed=v.seed, videos={0: (video, title)} if video else None)
        except RuntimeError as err:
            if video is None or "cannot render" not in str(err):
                raise
            log.warning("validation videos switched off: %s", err)
            self._video_failed, video = True, None
            results = run_qnet_episodes(self.qnet, self.env_cfg, geometries, self.norm_state, self.loader,
                                        seed=v.seed)
        return summarize(results), video

    def _axes(self) -> dict[str, float]:
        """The dashboard's x-axes at this moment: decisions, episodes, training wall time."""
        n = self.counters
        return {"time/decisions": float(n["frames"]), "time/episodes": float(n["episodes"]),
                "time/train_minutes": float(n["train_seconds"]) / 60.0}

    def _update(self, updates: int | None = None, demonstrations_only: bool = False) -> dict[str, float]:
        """``updates`` (default ``train.updates_per_batch``) optimiser steps on replay slices, plus
        ``demo.rows_per_update`` whole demonstrations each when the run has them; with
        ``demonstrations_only`` on demonstrations alone (the pre-training phase)."""
        from torchrl.modules import set_recurrent_mode

        c = self.cfg
        stats: dict[str, list[float]] = {"loss": [], "td_error": [], "q_value": [], "grad_norm": []}
        for _ in range(int(c.train.updates_per_batch) if updates is None else int(updates)):
            sample = None if demonstrations_only else self.replay.sample().to(self.device)
            with set_recurrent_mode(True):
                out = self.loss_module(sample) if sample is not None else None
                demo = None
                if self.demos is not None:
                    demo = self.loss_module(self.demos.sample(self.demo_cfg.rows_per_update).to(self.device))
            if out is None:  # pre-training: the demonstrations' loss is the loss
                out, demo = demo, None
            loss = out["loss"] if demo is None else out["loss"] + demo["loss"]
            self.optimizer.zero_grad(set_to_none=True)
            finite = bool(torch.isfinite(loss)) and bool(torch.isfinite(out["q_value"]).all())
            if finite:
                loss.backward()
                gn = _grad_norm(self.loss_module.parameters(), c.optim.max_grad_norm)
                finite = bool(torch.isfinite(gn))
            if not finite:
                # Nothing reaches the weights or the optimiser's state; the target network is not stepped.
                self.optimizer.zero_grad(set_to_none=True)
                self.counters["skipped_updates"] += 1
                self._nonfinite_in_row += 1
                if self._nonfinite_in_row == 1 or self._nonfinite_in_row % 100 == 0:
                    log.warning("non-finite loss, gradient or Q-value: update skipped (%d in a row, %d in all)",
                                self._nonfinite_in_row, self.counters["skipped_updates"])
                if int(c.train.skip_nonfinite) and self._nonfinite_in_row >= int(c.train.skip_nonfinite):
                    break
                continue
            self._nonfinite_in_row = 0
            self.optimizer.step()
            self.target_updater.step()
            if sample is not None:
                self.replay.update_priority(sample)  # a no-op for a uniform buffer
            self.counters["updates"] += 1
            stats["loss"].append(float(loss.detach()))
            stats["td_error"].append(float(out["td_error"]))
            stats["q_value"].append(float(out["q_value"]))
            stats["grad_norm"].append(float(gn))
            for key in out.keys():  # the boundary auxiliary's loss and errors (loss.aux_boundary_weight)
                if key.startswith("aux_"):
                    stats.setdefault(key, []).append(float(out[key]))
            for part in (out, demo):  # demonstrations: the margin loss and the greedy agreement
                if part is not None and "margin_loss" in part.keys():
                    stats.setdefault("demo_margin_loss", []).append(float(part["margin_loss"]))
                    stats.setdefault("demo_agreement", []).append(float(part["expert_agreement"]))
        metrics = {f"train/{k}": sum(v) / len(v) for k, v in stats.items() if v}
        metrics["train/skipped_updates"] = float(self.counters["skipped_updates"])
        limit = int(c.train.skip_nonfinite)
        if limit and self._nonfinite_in_row >= limit:
            self.stop_reason = (f"{self._nonfinite_in_row} updates in a row had a non-finite loss, gradient or "
                                "Q-value (the weights are intact: see docs on lowering optim.lr)")
        return metrics

    def _budget_left(self) -> bool:
        t, n = self.cfg.train, self.counters
        if t.total_frames is not None and n["frames"] >= t.total_frames:
            return False
        if t.total_episodes is not None and n["episodes"] >= t.total_episodes:
            return False
        if t.max_minutes is not None and n["train_seconds"] >= 60.0 * t.max_minutes:
            return False
        return True

    def _process_batch(self, batch) -> dict[str, float]:
        if batch.ndim > 1:
            batch = batch.reshape(-1)
        # Trajectory ids restart at 0 with every collector: offset them past the ids already in the
        # replay, so a resumed run never glues its first episode to the last stored one.
        traj = batch.get(("collector", "traj_ids"))
        worker = batch.get(WORKER_INDEX, None)
        if worker is not None:  # Ray: every remote collector counts its trajectories from 0
            traj = traj * int(self.cfg.collector.num_collectors) + worker.reshape(traj.shape)
        traj = traj + int(self.counters["traj_offset"])
        batch.set(("collector", "traj_ids"), traj)
        self.counters["max_traj_id"] = max(int(self.counters["max_traj_id"]), int(traj.max()))
        # Policy intermediates (features, Q-values) are recomputed by the loss: do not store them.
        drop = [k for k in POLICY_INTERMEDIATES if k in batch.keys()]
        self.replay.extend(batch.exclude(*drop) if drop else batch)
        n = batch.numel()
        nxt = batch.get("next")
        done = nxt.get("done").reshape(-1)
        n_done = int(done.sum())
        macro = nxt.get("macro_steps", None)
        prims = int(macro.sum()) if macro is not None else n
        self.counters["frames"] += n
        self.counters["primitive_steps"] += prims
        self.counters["episodes"] += n_done
        eps = self.schedule.step(frames=n, episodes=n_done)
        metrics = {
            "train/epsilon": eps,
            "train/replay_size": float(len(self.replay)),
            "train/episodes": float(self.counters["episodes"]),
            "train/primitive_steps": float(self.counters["primitive_steps"]),
            "train/reward_per_decision": float(nxt.get("reward").float().mean()),
        }
        if n_done:
            ret = nxt.get("episode_reward")[done].float()
            status = nxt.get("status")[done].float()
            metrics["train/episode_return"] = float(ret.mean())
            metrics["train/episode_success"] = float(status[:, 0].mean())
            metrics["train/episode_lost_hold"] = float(status[:, 1].mean())
            metrics["train/episode_peeled"] = float(status[:, 3].mean())
            steps = nxt.get("step_count", None)
            if steps is not None:
                metrics["train/episode_decisions"] = float(steps[done].float().mean())
        return metrics

    # ------------------------------------------------------------------ main loop
    def run(self) -> dict:
        """Train until a budget is reached; checkpoint at the end. Returns the final summary."""
        if not self._built:
            self.build()
        c = self.cfg
        t, n = c.train, self.counters
        bar = None
        if t.progress:
            from tqdm.auto import tqdm

            total = t.total_frames if t.total_frames is not None else None
            bar = tqdm(total=total, initial=n["frames"], desc=self.exp_name, unit="dec", dynamic_ncols=True)
        if self.demos is not None and n["updates"] == 0 and self.demo_cfg.pretrain_updates:
            self._pretrain()
        self._last_ckpt_time = time.monotonic()
        start_frames = n["frames"]
        start_seconds = n["train_seconds"]
        t_start = time.monotonic()
        interrupted = False
        self.watchdog = self._start_watchdog()
        try:
            if self._budget_left():
                it = iter(self.collector)
                while True:
                    t_iter = time.monotonic()
                    with self._collector_call("waiting for a batch"):
                        batch = next(it)
                    t_collect = time.monotonic() - t_iter
                    metrics = self._process_batch(batch)
                    n["batches"] += 1
                    t_up = time.monotonic()
                    if len(self.replay) >= max(1, int(t.learning_starts)) and n["frames"] >= int(t.init_random_frames):
                        metrics.update(self._update())
                    # weights and the exploration epsilon (a buffer) to the collector's policy
                    with self._collector_call("sending the weights"):
                        self.collector.update_policy_weights_()
                    t_update = time.monotonic() - t_up
                    n["train_seconds"] = start_seconds + (time.monotonic() - t_start)
                    rate = (n["frames"] - start_frames) / max(1e-9, time.monotonic() - t_start)
                    metrics.update(
                        {
                            "time/collect_seconds": t_collect,
                            "time/update_seconds": t_update,
                            "time/decisions_per_second": rate,
                            "time/train_minutes": n["train_seconds"] / 60.0,
                            "train/updates": float(n["updates"]),
                        }
                    )
                    self.logger.log(metrics, step=n["frames"], axes=self._axes())
                    if bar is not None:
                        bar.update(batch.numel())
                        post = {"eps": f"{metrics['train/epsilon']:.3f}", "ep": n["episodes"]}
                        if "train/loss" in metrics:
                            post["loss"] = f"{metrics['train/loss']:.3g}"
                        if self.last_eval is not None:
                            post["val_eta"] = f"{self.last_eval['eta']:.2f}"
                        bar.set_postfix(post)
                    if self.stop_requested or self.stop_reason is not None:
                        interrupted = True
                        break
                    ev = int(c.eval.every_frames)
                    if ev > 0 and int(c.eval.episodes) > 0 and n["frames"] - n["last_eval_frames"] >= ev:
                        self.validate()
                        n["train_seconds"] = start_seconds + (time.monotonic() - t_start)
                    if not self._budget_left():
                        break
                    if self.stop_requested:
                        interrupted = True
                        break
                    if self._checkpoint_due():
                        self.save()
        except KeyboardInterrupt:  # a SIGINT when no handler was installed (not the main thread)
            interrupted = True
        except run_control.CollectorFailure as err:
            interrupted = True
            self.stop_reason = f"the collector failed: {err}"
        finally:
            if bar is not None:
                bar.close()
            if self.watchdog is not None:
                self.watchdog.stop()
        if interrupted:
            why = self.stop_reason or (f"signal {self.stop_signal}" if self.stop_signal else "interrupted")
            log.warning("stopping (%s): writing a final checkpoint", why)
        n["train_seconds"] = start_seconds + (time.monotonic() - t_start)
        if not interrupted and c.eval.at_end and int(c.eval.episodes) > 0 and n["last_eval_frames"] != n["frames"]:
            self.validate()
        path = self.save()
        exit_code = 1 if self.stop_reason is not None else run_control.exit_status(self.stop_signal)
        summary = {
            "run_dir": str(self.run_dir),
            "checkpoint": str(path),
            "exp_name": self.exp_name,
            "run_id": self.run_id,
            "counters": dict(n),
            "replay_size": len(self.replay),
            "last_eval": self.last_eval,
            "interrupted": interrupted,
            "stop_reason": self.stop_reason,
            "stop_signal": self.stop_signal,
            "exit_status": exit_code,
        }
        ckpt_lib.atomic_write_text(self.run_dir / "summary.json", json.dumps(summary, indent=1, default=str))
        if interrupted:
            log.warning("final checkpoint %s (%d decisions); continue with: python -m velcro_rl.train resume=%s",
                        path, n["frames"], self.run_dir)
        return summary

    def _pretrain(self) -> None:
        """DQfD's pre-training: ``demo.pretrain_updates`` updates on the demonstrations alone, logged
        at decision 0 (they count in ``updates``)."""
        t0 = time.monotonic()
        metrics = self._update(self.demo_cfg.pretrain_updates, demonstrations_only=True)
        metrics["time/pretrain_seconds"] = time.monotonic() - t0
        self.logger.log({f"pretrain/{k.split('/', 1)[1]}" if k.startswith("train/") else k: v
                         for k, v in metrics.items()}, step=self.counters["frames"], axes=self._axes())
        self._event("pretrain", updates=int(self.demo_cfg.pretrain_updates), seconds=time.monotonic() - t0,
                    **{k: metrics[k] for k in ("train/demo_agreement", "train/loss") if k in metrics})

    def request_stop(self, signum: int | None = None) -> None:
        """Stop after the current iteration with a final checkpoint (signal handlers call this)."""
        self.stop_requested = True
        if signum is not None and self.stop_signal is None:
            self.stop_signal = int(signum)

    def describe_kept(self) -> str:
        """What an immediate exit keeps: the last complete checkpoint."""
        latest = ckpt_lib.latest_checkpoint(self.run_dir)
        if latest is None:
            return "No checkpoint was written yet: this run's progress is lost."
        try:
            frames = json.loads((latest / ckpt_lib.MANIFEST).read_text())["step"]
        except (OSError, ValueError, KeyError):
            frames = "?"
        return (f"Kept: the checkpoint {latest} ({frames} decisions); "
                f"resume with: python -m velcro_rl.train resume={self.run_dir}")

    def _worker_processes(self) -> list:
        return list(getattr(self.collector, "procs", None) or [])

    def _start_watchdog(self) -> run_control.CollectorWatchdog | None:
        t = self.cfg.train
        if not t.async_collection or threading.current_thread() is not threading.main_thread():
            return None
        return run_control.CollectorWatchdog(self._worker_processes, timeout_s=float(t.worker_timeout_s),
                                             first_timeout_s=float(t.worker_startup_timeout_s)).start()

    def _collector_call(self, what: str):
        """Guard a blocking collector call with the watchdog (a no-op without worker processes)."""
        if self.watchdog is None:
            return contextlib.nullcontext()
        return self.watchdog.waiting(what)

    def _checkpoint_due(self) -> bool:
        c, n = self.cfg.checkpoint, self.counters
        if int(c.every_frames) > 0 and n["frames"] - n["last_ckpt_frames"] >= int(c.every_frames):
            return True
        if c.every_minutes is not None and time.monotonic() - self._last_ckpt_time >= 60.0 * float(c.every_minutes):
            return True
        return False

    def _stop_ray(self) -> None:
        """Stop the local Ray cluster this run started (an existing cluster is left running)."""
        if getattr(self, "_started_ray", False):
            import ray

            ray.shutdown()
            self._started_ray = False

    def close(self) -> None:
        """Release the collector, env and logger."""
        for closer in (
            lambda: run_control.shutdown_with_timeout(self.collector.shutdown, self._worker_processes()),
            lambda: self.env.close() if self.env is not None and not self.env.is_closed else None,
            lambda: self.logger.close(),
            self._stop_ray,
        ):
            try:
                closer()
            except Exception:  # noqa: BLE001
                pass


WORKER_SEED_STRIDE = 104_729
"""Env-seed offset between collector workers (a prime far above any restart offset); worker 0 keeps
the run's own seed, so one worker collects exactly what it did before."""


def _worker_env(env_cfg, primers, norm_state, factory, worker_index=None):
    """Build the training env inside a collector worker process (local or Ray).

    The worker asks the kernel to kill it when the training process dies (Linux
    ``PR_SET_PDEATHSIG``), so a SIGKILLed run leaves no orphan collector spinning. ``worker_index``
    (Ray) adds :class:`~velcro_rl.envs.transforms.WorkerIndex`.
    """
    from velcro_rl.envs.torchrl_env import make_env

    torch.set_num_threads(1)
    run_control.ignore_stop_signals()
    _die_with_parent()
    env = make_env(env_cfg, policy_primers=primers, norm_state=norm_state, dm_env_factory=factory)
    if worker_index is not None:
        from velcro_rl.envs.transforms import WorkerIndex

        env.append_transform(WorkerIndex(worker_index))
    return env


def _die_with_parent() -> None:
    import multiprocessing

    if not sys.platform.startswith("linux") or multiprocessing.parent_process() is None:
        return  # only in worker processes (never tie the training process to its shell)
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent already died before the call
            os._exit(1)
    except OSError:
        pass


def _grad_norm(params, max_norm: float | None) -> torch.Tensor:
    """Total gradient norm, clipped to ``max_norm`` when set (``None``: measured only)."""
    return torch.nn.utils.clip_grad_norm_(params, float("inf") if max_norm is None else float(max_norm))


def make_optimizer(params, cfg) -> torch.optim.Optimizer:
    """RMSProp (default), Adam or SGD from an :class:`~velcro_rl.config.OptimConfig`."""
    params = list(params)
    if cfg.name == "rmsprop":
        return torch.optim.RMSprop(params, lr=cfg.lr, alpha=cfg.alpha, eps=cfg.eps, momentum=cfg.momentum,
                                   weight_decay=cfg.weight_decay)
    if cfg.name == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, eps=cfg.eps, weight_decay=cfg.weight_decay)
    if cfg.name == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    raise ValueError(f"optim.name must be rmsprop, adam or sgd, got {cfg.name!r}")


def train(cfg, run_dir=None, loader=None, overrides: Sequence[str] = (), groups: dict | None = None) -> dict:
    """Run one training job programmatically (no Hydra needed); returns its summary dict.

    SIGINT and SIGTERM stop the run after the current iteration with a final checkpoint (a second
    one exits at once); the summary's ``exit_status`` is then ``128 + signal``, 1 if the run could not
    go on (``stop_reason``), else 0.
    """
    torch.set_num_threads(1)
    run_control.use_standard_start_method()
    trainer = Trainer(cfg, run_dir=run_dir, loader=loader, overrides=overrides, groups=groups)
    try:
        with run_control.GracefulStop(trainer.request_stop, trainer.describe_kept):
            return trainer.run()
    finally:
        trainer.close()


def _task_overrides() -> list[str]:
    try:
        from hydra.core.hydra_config import HydraConfig

        return list(HydraConfig.get().overrides.task)
    except Exception:  # noqa: BLE001
        return []


def _hydra_choices() -> dict:
    try:
        from hydra.core.hydra_config import HydraConfig

        return dict(HydraConfig.get().runtime.choices)
    except Exception:  # noqa: BLE001
        return {}


def _hydra_output_dir() -> str | None:
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get().runtime.output_dir
    except Exception:  # noqa: BLE001
        return None


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="train")
def _hydra_main(cfg: DictConfig) -> float | None:
    run_dir = cfg.run_dir or _hydra_output_dir()
    summary = train(cfg, run_dir=run_dir, overrides=_task_overrides(), groups=_hydra_choices())
    last = summary.get("last_eval") or {}
    print(json.dumps({"run_dir": summary["run_dir"], "frames": summary["counters"]["frames"],
                      "episodes": summary["counters"]["episodes"], "val_eta": last.get("eta"),
                      "val_G": last.get("G"), "exit_status": summary["exit_status"]}))
    if summary["stop_reason"]:
        log.error("training stopped: %s", summary["stop_reason"])
    if summary["exit_status"]:
        sys.stdout.flush()
        raise SystemExit(summary["exit_status"])
    eta = last.get("eta")
    return None if eta is None or (isinstance(eta, float) and math.isnan(eta)) else float(eta)


def main() -> None:
    """Console-script entry point (``velcro-train``)."""
    _hydra_main()


if __name__ == "__main__":
    # Run the importable module's copy: launchers that pickle the task function to other processes
    # (joblib's loky, submitit) then pickle it by reference, not this __main__ copy by value.
    from velcro_rl import train as _importable

    _importable.main()
