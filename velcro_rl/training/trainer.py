"""One training run: build every component from a config, then collect -> ingest -> learn -> callbacks.

Pipeline: ``make_env`` (with the Q-network's state primer) -> :class:`torchrl.collectors.Collector`
(one transition per decision, epsilon-greedy; :mod:`~velcro_rl.training.collection`) ->
:class:`~velcro_rl.training.ingest.BatchIngestor` (sequence replay, counters, epsilon) ->
:class:`~velcro_rl.training.learner.Learner` (double-DQN updates) -> metrics (``train/``, ``eval/``,
``time/``) through a TorchRL logger -> callbacks (:mod:`~velcro_rl.training.callbacks`: progress bar,
greedy validation on fixed geometries, periodic checkpoints) -> a final atomic checkpoint in
``<run_dir>/checkpoints``.

The run directory also holds ``config.yaml`` (resolved config), ``events.jsonl`` (checkpoints,
resumes, validations) and ``summary.json`` (final counters and last validation).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import random
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from velcro_rl.audio.reward import RewardConfig, reward_loader
from velcro_rl.envs import names as env_names
from velcro_rl.envs.loaders import resolve_loader, train_factory
from velcro_rl.envs.torchrl_env import (
    EnvConfig,
    estimate_normalizer_state,
    make_env,
    normalizer_state,
)
from velcro_rl.evaluation.metrics import flat_metrics
from velcro_rl.modules import build_exploration, build_q_network
from velcro_rl.modules.config import ExplorationConfig, QNetConfig
from velcro_rl.modules.symmetry import symmetric_norm_state
from velcro_rl.objectives import DQNConfig, make_loss
from velcro_rl.training import collection
from velcro_rl.training.callbacks import Callback, default_callbacks
from velcro_rl.training.config import validate_train_config
from velcro_rl.training.demonstrations import DemoConfig, record_run_demonstrations
from velcro_rl.training.ingest import BatchIngestor
from velcro_rl.training.learner import Learner, make_optimizer
from velcro_rl.training.logger import (
    EventLog,
    MetricLogger,
    default_exp_name,
    run_tags,
    sweep_name,
)
from velcro_rl.training.replay import ReplayConfig, make_replay_buffer
from velcro_rl.training.resume import (
    apply_leaf_overrides,
    group_selections,
    schema_config,
)
from velcro_rl.training.validation import Validator
from velcro_rl.utils import checkpoint as ckpt_lib
from velcro_rl.utils import run_control
from velcro_rl.utils.structured import to_dataclass

log = logging.getLogger("velcro_rl.train")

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
"""The run's counters, saved in every checkpoint (``train_seconds`` sums the wall time of all restarts)."""


class Trainer:
    """One training run: builds every component from a config, runs the loop, checkpoints.

    Args:
        cfg: a :class:`~velcro_rl.training.config.TrainConfig`-shaped config (DictConfig, dict or dataclass).
        run_dir: where checkpoints and logs go (default: ``cfg.run_dir`` or the current directory).
        loader: a dm_control loader ``loader(name_or_geometry, seed=None, **kw)``; default from
            ``cfg.env_factory`` (else ``velcro_rl.envs.load``).
        overrides: when ``cfg.resume`` is set, the command line applied to the saved config (see
            :func:`~velcro_rl.training.resume.apply_leaf_overrides`).
        groups: Hydra's config-group choices of this launch (saved with the checkpoints, so that a
            resume can tell a repeated selection from a changed one).
        callbacks: the loop's extensions (default :func:`~velcro_rl.training.callbacks.default_callbacks`).

    After :meth:`build`, the parts are public: ``qnet``, ``loss_module``, ``optimizer``,
    ``target_updater``, ``replay``, ``schedule``, ``collector``, ``logger``, ``ingestor``
    (:meth:`~velcro_rl.training.ingest.BatchIngestor.ingest`), ``learner``
    (:meth:`~velcro_rl.training.learner.Learner.update`) and ``validator``.
    """

    def __init__(self, cfg, run_dir: str | os.PathLike | None = None, loader=None, overrides: Sequence[str] = (),
                 groups: dict | None = None, callbacks: Sequence[Callback] | None = None):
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
        self.loader = loader if loader is not None else resolve_loader(cfg.env_factory)
        self.train_loader = self.loader
        """The training envs' loader: :attr:`loader`, or with ``reward=audio`` its audio-reward wrap (:meth:`build`)."""
        self.device = torch.device(cfg.device)
        self.callbacks = list(callbacks) if callbacks is not None else default_callbacks(cfg)
        self.events = EventLog(self.run_dir)
        self.counters: dict[str, Any] = {k: 0 for k in COUNTERS}
        self.counters["train_seconds"] = 0.0
        self.counters["max_traj_id"] = -1
        self.last_eval: dict | None = None
        self.last_checkpoint_time = time.monotonic()
        self.stop_requested = False
        """Set (e.g. by a signal handler) to stop after the current iteration, with a checkpoint."""
        self.stop_signal: int | None = None
        """The signal that requested the stop, if any (the app exits with ``128 + signal``)."""
        self.stop_reason: str | None = None
        """Set when the run cannot go on (collector failure, diverging updates): checkpoint, exit 1."""
        self.resumed_replay: dict[str, int] = {"replay_size": 0, "replay_staged": 0}
        self.watchdog: run_control.CollectorWatchdog | None = None
        # the parts :meth:`build` makes
        self.qnet = self.explore_policy = self.schedule = None
        self.loss_module = self.target_updater = self.optimizer = self.replay = self.demos = None
        self.learner: Learner | None = None
        self.ingestor: BatchIngestor | None = None
        self.logger: MetricLogger | None = None
        self.norm_state: dict | None = None
        self.exp_name: str = cfg.exp_name or default_exp_name(cfg)
        self.run_id: str | None = None
        self.collector = None
        self.env = None
        self.started_ray = False
        self._clock_start = (time.monotonic(), 0.0, 0)  # (monotonic, train_seconds, frames) at run()
        self._built = False
        self.build_configs()

    # ------------------------------------------------------------------ building
    def build_configs(self) -> None:
        """The component dataclasses of the config: ``env_cfg``, ``qnet_cfg``, ``explore_cfg``,
        ``loss_cfg``, ``replay_cfg``, ``demo_cfg`` (their checks run here, before anything is built),
        and the ``validator``."""
        c = self.cfg
        self.env_cfg: EnvConfig = to_dataclass(EnvConfig, c.env)
        if c.eval.envs:
            unknown = [e for e in c.eval.envs if e not in env_names()]
            if unknown:
                raise ValueError(f"eval.envs: unknown environment(s) {unknown}; choose from {env_names()}")
        self.qnet_cfg = to_dataclass(QNetConfig, c.agent.qnet)
        self.explore_cfg = to_dataclass(ExplorationConfig, c.exploration)
        self.loss_cfg = to_dataclass(DQNConfig, c.loss)
        self.replay_cfg = to_dataclass(ReplayConfig, c.replay)
        self.demo_cfg = to_dataclass(DemoConfig, c.demo)
        if self.loss_cfg.aux_boundary_weight > 0:
            # the auxiliary head regresses the simulator's boundary: the training env must report it
            # (privileged entries; the policy never reads them, evaluation envs do not get them)
            kwargs = {**self.env_cfg.task_kwargs, "privileged": True}
            self.env_cfg = dataclasses.replace(self.env_cfg, task_kwargs=kwargs)
        self.validator = Validator(c.eval, self.env_cfg, self.loader, self.run_dir / "videos")

    def build(self) -> None:
        """Construct networks, loss, replay, optimiser, environments, logger and collector (and resume)."""
        c = self.cfg
        torch.manual_seed(c.seed)
        random.seed(c.seed)
        np.random.seed(c.seed)
        rs = self.resume_state
        self.qnet = build_q_network(self.qnet_cfg).to(self.device)
        self.explore_policy, self.schedule = build_exploration(self.qnet.policy, self.explore_cfg)
        self.loss_module, self.target_updater = make_loss(self.qnet, self.loss_cfg, expert_margin=self.demo_cfg.margin,
                                                          expert_weight=self.demo_cfg.margin_weight)
        self.loss_module.to(self.device)
        self.optimizer = make_optimizer(self.loss_module.parameters(), c.optim)
        self.replay = make_replay_buffer(self.replay_cfg)
        if rs is not None:
            self._load_state(rs)
        self.train_loader = reward_loader(to_dataclass(RewardConfig, c.reward), self.loader, self.env_cfg.name,
                                          self.env_cfg.task_kwargs, self.run_dir)
        env_fns, env_cfg, primers = self._build_envs(rs["norm_state"] if rs is not None else None)
        self.demos = self._record_demonstrations(env_cfg, primers) if self.demo_cfg.episodes else None
        self.learner = Learner(self.loss_module, self.target_updater, self.optimizer, self.replay, self.counters,
                               max_grad_norm=c.optim.max_grad_norm, skip_nonfinite=c.train.skip_nonfinite,
                               demos=self.demos, demo_rows=self.demo_cfg.rows_per_update, device=self.device)
        self.ingestor = BatchIngestor(self.replay, self.schedule, self.counters, c.collector.num_collectors)
        self._build_logger(rs)
        self.collector, self.started_ray = collection.make_collector(
            self.explore_policy, c.train, c.collector, self.counters["frames"], env=self.env, env_fns=env_fns,
            device=self.device)
        workers = [p.pid for p in collection.worker_processes(self.collector)]
        if workers:
            self.events.write("collector", worker_pids=workers)
        (self.run_dir / "config.yaml").write_text(OmegaConf.to_yaml(c, resolve=True))
        if rs is not None:
            self.events.write("resume", checkpoint=str(self.resume_dir), **self.resumed_replay,
                              **{k: self.counters[k] for k in ("frames", "episodes", "updates", "batches")})
            # last: building the logger and the collector draws from the generators (policy and spec
            # checks, run ids), so the first resumed iteration starts where the checkpoint left them
            ckpt_lib.restore_rng_state(rs["rng"])
        self._built = True

    def _build_envs(self, norm_state):
        """``(env_fns, env_cfg, primers)``: the training env here (``self.env``) or one constructor per
        collector worker (``env_fns``), and the normalisation statistics (``self.norm_state``)."""
        c = self.cfg
        # Each (re)start seeds its env differently so a resumed run sees new geometries.
        env_cfg = dataclasses.replace(self.env_cfg, seed=self.env_cfg.seed + 7919 * self.counters["restarts"])
        primer = self.qnet.make_primer()
        primers = [primer] if primer is not None else []
        factory = train_factory(self.train_loader, self.env_cfg.name, self.env_cfg.task_kwargs)
        if self.qnet_cfg.symmetry == "c4" and env_cfg.normalize:
            norm_state = symmetric_norm_state(norm_state, lambda: estimate_normalizer_state(env_cfg, factory))
        if not (c.train.async_collection or c.collector.backend == "ray"):
            self.env = make_env(env_cfg, policy_primers=primers, norm_state=norm_state, dm_env_factory=factory)
            self.norm_state = normalizer_state(self.env)
            return None, env_cfg, primers
        # The env lives in the collector's worker process(es); the statistics are fixed here first.
        if env_cfg.normalize and norm_state is None:
            norm_state = estimate_normalizer_state(env_cfg, factory)
        self.norm_state = norm_state if env_cfg.normalize else None
        fns = collection.worker_env_fns(env_cfg, primers, self.norm_state, factory, c.collector.num_collectors,
                                        ray=c.collector.backend == "ray")
        return fns, env_cfg, primers

    def _build_logger(self, rs: dict | None) -> None:
        c = self.cfg
        self.logger = MetricLogger(
            c.logger.backend,
            self.run_dir,
            self.exp_name,
            run_id=rs.get("run_id") if rs is not None else None,
            resume_step=self.counters["frames"] if rs is not None else None,
            project=c.logger.project,
            offline=c.logger.offline,
            config=OmegaConf.to_container(c, resolve=True),
            entity=c.logger.entity,
            group=c.logger.group or sweep_name(),
            tags=[*c.logger.tags, *run_tags(c)],
            job_type=self.exp_name.rsplit("-s", 1)[0],
        )
        self.run_id = self.logger.run_id
        self.logger.summarize_best([f"eval/{name}/eta" for name in self.validation_envs()])

    def _record_demonstrations(self, env_cfg, primers):
        """The run's demonstrations (``demo.*``; :func:`record_run_demonstrations`). ``env_cfg`` carries
        this start's seed; the demonstrations' own seed is the run's (the same on every restart)."""
        env_cfg = dataclasses.replace(env_cfg, seed=self.env_cfg.seed, task_kwargs=self.env_cfg.task_kwargs)
        demos, summary, seconds = record_run_demonstrations(self.demo_cfg, env_cfg, self.train_loader, primers,
                                                            self.norm_state, progress=bool(self.cfg.train.progress))
        self.events.write("demonstrations", seconds=seconds, **summary)
        log.info("recorded %d demonstrations (%s, %d decisions) in %.0f s", len(demos), self.demo_cfg.demonstrator,
                 summary["decisions"], seconds)
        return demos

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
        if not replay_dir.exists():
            if s["replay_size"]:
                log.warning("checkpoint has no replay buffer (checkpoint.save_replay=false): starting empty")
            return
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

    def save(self) -> Path:
        """Write a checkpoint now (atomic)."""
        c = self.cfg.checkpoint
        self.counters["last_ckpt_frames"] = self.counters["frames"]
        extras = {"replay": lambda p: self.replay.dumps(str(p))} if c.save_replay else {}
        path = ckpt_lib.save_checkpoint(self.run_dir, self.counters["frames"], self.state_dict(), extras, keep=c.keep)
        self.last_checkpoint_time = time.monotonic()
        self.events.write("checkpoint", path=str(path), replay_size=len(self.replay),
                          replay_staged=int(getattr(self.replay, "num_staged", 0)),
                          **{k: self.counters[k] for k in ("frames", "episodes", "updates", "batches")})
        return path

    # ------------------------------------------------------------------ loop parts
    def validation_envs(self) -> dict[str, Any]:
        """``{label: environment}`` of the validation set (see :meth:`Validator.envs`)."""
        return self.validator.envs()

    def validate(self) -> dict:
        """Greedy episodes on the fixed validation set of every validation env.

        Logs ``eval/<env>/<metric>``; returns the summary of the first env (also kept as
        ``last_eval``, with every env's summary under ``last_eval["envs"]``).
        """
        t0 = time.monotonic()
        frames = self.counters["frames"]
        by_env, video = self.validator.run(self.qnet, self.norm_state, frames, self.exp_name)
        metrics = {}
        for env_name, s in by_env.items():
            metrics.update(flat_metrics(s, prefix=f"eval/{env_name}/"))
        seconds = time.monotonic() - t0
        first_name = next(iter(by_env))
        summary = {**by_env[first_name], "seconds": seconds}
        self.counters["last_eval_frames"] = frames
        self.last_eval = {"frames": frames, "env": first_name, **summary, "envs": {k: dict(s) for k, s in by_env.items()}}
        metrics["time/eval_seconds"] = seconds
        self.logger.log(metrics, step=frames, axes=self.axes())
        if video is not None:
            self.logger.log_video_file(f"eval/{first_name}/video", video, step=frames)
        self.events.write("eval", frames=frames, **{k: summary[k] for k in ("eta", "G", "t_f", "episodes")},
                          envs={k: {m: s[m] for m in ("eta", "G", "t_f")} for k, s in by_env.items()},
                          **({"video": str(video)} if video is not None else {}))
        return summary

    def axes(self) -> dict[str, float]:
        """The dashboard's x-axes at this moment: decisions, episodes, training wall time."""
        n = self.counters
        return {"time/decisions": float(n["frames"]), "time/episodes": float(n["episodes"]),
                "time/train_minutes": float(n["train_seconds"]) / 60.0}

    def learn(self) -> dict[str, float]:
        """``train.updates_per_batch`` learner steps once the replay holds ``train.learning_starts``
        decisions and the random phase (``train.init_random_frames``) is over; else nothing."""
        t = self.cfg.train
        if len(self.replay) < max(1, int(t.learning_starts)) or self.counters["frames"] < int(t.init_random_frames):
            return {}
        metrics = self.learner.update(int(t.updates_per_batch))
        self.stop_reason = self.stop_reason or self.learner.stop_reason
        return metrics

    def step(self, batches) -> dict[str, float]:
        """One iteration: collect a batch, ingest it, learn, send the weights to the collector, log."""
        n = self.counters
        t0 = time.monotonic()
        with self._collector_call("waiting for a batch"):
            batch = next(batches)
        t_collect = time.monotonic() - t0
        metrics = self.ingestor.ingest(batch)
        n["batches"] += 1
        t1 = time.monotonic()
        metrics.update(self.learn())
        with self._collector_call("sending the weights"):  # weights and the exploration epsilon (a buffer)
            self.collector.update_policy_weights_()
        t_update = time.monotonic() - t1
        self._tick()
        start, _, start_frames = self._clock_start
        metrics.update({
            "time/collect_seconds": t_collect,
            "time/update_seconds": t_update,
            "time/decisions_per_second": (n["frames"] - start_frames) / max(1e-9, time.monotonic() - start),
            "time/train_minutes": n["train_seconds"] / 60.0,
            "train/updates": float(n["updates"]),
        })
        self.logger.log(metrics, step=n["frames"], axes=self.axes())
        return metrics

    def _budget_left(self) -> bool:
        t, n = self.cfg.train, self.counters
        if t.total_frames is not None and n["frames"] >= t.total_frames:
            return False
        if t.total_episodes is not None and n["episodes"] >= t.total_episodes:
            return False
        return t.max_minutes is None or n["train_seconds"] < 60.0 * t.max_minutes

    def _tick(self) -> None:
        """Advance ``train_seconds`` (the wall time of this process's run, added to the earlier restarts')."""
        start, seconds, _ = self._clock_start
        self.counters["train_seconds"] = seconds + (time.monotonic() - start)

    def _notify(self, hook: str, *args) -> None:
        for callback in self.callbacks:
            getattr(callback, hook)(self, *args)

    # ------------------------------------------------------------------ main loop
    def run(self) -> dict:
        """Train until a budget is reached; checkpoint at the end. Returns the final summary."""
        if not self._built:
            self.build()
        n = self.counters
        if self.demos is not None and n["updates"] == 0 and self.demo_cfg.pretrain_updates:
            self._pretrain()
        self.last_checkpoint_time = time.monotonic()
        self._clock_start = (time.monotonic(), float(n["train_seconds"]), int(n["frames"]))
        interrupted = False
        self.watchdog = self._start_watchdog()
        self._notify("on_train_start")
        try:
            if self._budget_left():
                batches = iter(self.collector)
                while True:
                    metrics = self.step(batches)
                    self._notify("on_batch_logged", metrics)
                    if self.stop_requested or self.stop_reason is not None:
                        interrupted = True
                        break
                    self._notify("on_step_end")
                    self._tick()  # validation's time counts in the budget
                    if not self._budget_left():
                        break
                    if self.stop_requested:
                        interrupted = True
                        break
                    self._notify("on_before_next_batch")
        except KeyboardInterrupt:  # a SIGINT when no handler was installed (not the main thread)
            interrupted = True
        except run_control.CollectorFailure as err:
            interrupted = True
            self.stop_reason = f"the collector failed: {err}"
        finally:
            if self.watchdog is not None:
                self.watchdog.stop()
        self._tick()
        self._notify("on_train_end", interrupted)
        if interrupted:
            why = self.stop_reason or (f"signal {self.stop_signal}" if self.stop_signal else "interrupted")
            log.warning("stopping (%s): writing a final checkpoint", why)
        return self._finish(self.save(), interrupted)

    def _finish(self, path: Path, interrupted: bool) -> dict:
        """The run's summary (also written to ``summary.json``)."""
        n = self.counters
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
        metrics = self.learner.update(self.demo_cfg.pretrain_updates, demonstrations_only=True)
        self.stop_reason = self.stop_reason or self.learner.stop_reason
        metrics["time/pretrain_seconds"] = time.monotonic() - t0
        self.logger.log({f"pretrain/{k.split('/', 1)[1]}" if k.startswith("train/") else k: v
                         for k, v in metrics.items()}, step=self.counters["frames"], axes=self.axes())
        self.events.write("pretrain", updates=int(self.demo_cfg.pretrain_updates), seconds=time.monotonic() - t0,
                          **{k: metrics[k] for k in ("train/demo_agreement", "train/loss") if k in metrics})

    # ------------------------------------------------------------------ stopping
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

    def _start_watchdog(self) -> run_control.CollectorWatchdog | None:
        t = self.cfg.train
        if not t.async_collection or threading.current_thread() is not threading.main_thread():
            return None
        return run_control.CollectorWatchdog(lambda: collection.worker_processes(self.collector),
                                             timeout_s=float(t.worker_timeout_s),
                                             first_timeout_s=float(t.worker_startup_timeout_s)).start()

    def _collector_call(self, what: str):
        """Guard a blocking collector call with the watchdog (a no-op without worker processes)."""
        if self.watchdog is None:
            return contextlib.nullcontext()
        return self.watchdog.waiting(what)

    def close(self) -> None:
        """Release the collector, env and logger (and the Ray cluster this run started)."""
        def stop_ray():
            if self.started_ray:
                import ray

                ray.shutdown()
                self.started_ray = False

        closers = [
            lambda: run_control.shutdown_with_timeout(self.collector.shutdown, collection.worker_processes(self.collector))
            if self.collector is not None else None,
            lambda: self.env.close() if self.env is not None and not self.env.is_closed else None,
            lambda: self.logger.close(),
            stop_ray,
        ]
        for closer in closers:
            try:
                closer()
            except Exception:  # noqa: BLE001
                pass


def train(cfg, run_dir=None, loader=None, overrides: Sequence[str] = (), groups: dict | None = None,
          callbacks: Sequence[Callback] | None = None) -> dict:
    """Run one training job programmatically (no Hydra needed); returns its summary dict.

    SIGINT and SIGTERM stop the run after the current iteration with a final checkpoint (a second
    one exits at once); the summary's ``exit_status`` is then ``128 + signal``, 1 if the run could not
    go on (``stop_reason``), else 0.
    """
    torch.set_num_threads(1)
    run_control.use_standard_start_method()
    trainer = Trainer(cfg, run_dir=run_dir, loader=loader, overrides=overrides, groups=groups, callbacks=callbacks)
    try:
        with run_control.GracefulStop(trainer.request_stop, trainer.describe_kept):
            return trainer.run()
    finally:
        trainer.close()
