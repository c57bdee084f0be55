"""Where training episodes are collected: the collector, and the environment inside each worker.

Three shapes, chosen by the config: in the training process itself (``train.async_collection=false``),
in local worker processes that collect the next batch while the learner updates
(``train.async_collection=true``, ``collector.num_collectors`` workers, the default experiment's), or on
Ray's remote workers (``collector=ray``, :mod:`velcro_rl.training.ray_collection`). Every worker builds
its own environment from a picklable factory (:func:`worker_env_fns`) with its own geometry stream.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import signal
import sys

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

from velcro_rl.envs.torchrl_env import make_env
from velcro_rl.envs.transforms import WorkerIndex
from velcro_rl.utils import run_control

WORKER_SEED_STRIDE = 104_729
"""Env-seed offset between collector workers (a prime far above any restart offset); worker 0 keeps
the run's own seed, so one worker collects exactly what it did before."""


def worker_env_fns(env_cfg, primers, norm_state, factory, num_collectors: int, ray: bool = False) -> list:
    """One picklable env constructor per collector worker, worker ``i`` seeded
    ``env_cfg.seed + WORKER_SEED_STRIDE * i``; on Ray each env also stamps its worker index."""
    return [
        functools.partial(worker_env, dataclasses.replace(env_cfg, seed=env_cfg.seed + WORKER_SEED_STRIDE * i),
                          primers, norm_state, factory, worker_index=i if ray else None)
        for i in range(int(num_collectors))
    ]


def worker_env(env_cfg, primers, norm_state, factory, worker_index=None):
    """Build the training env inside a collector worker process (local or Ray).

    The worker asks the kernel to kill it when the training process dies (Linux
    ``PR_SET_PDEATHSIG``), so a SIGKILLed run leaves no orphan collector spinning. ``worker_index``
    (Ray) adds :class:`~velcro_rl.envs.transforms.WorkerIndex`.
    """
    torch.set_num_threads(1)
    run_control.ignore_stop_signals()
    _die_with_parent()
    env = make_env(env_cfg, policy_primers=primers, norm_state=norm_state, dm_env_factory=factory)
    if worker_index is not None:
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


def make_collector(policy, loop_cfg, collector_cfg, frames_so_far: int, env=None, env_fns=None,
                   device: torch.device | str = "cpu"):
    """``(collector, started_ray)``: the run's TorchRL collector.

    ``env`` (an env in this process) or ``env_fns`` (one constructor per worker, from
    :func:`worker_env_fns`) gives the environments; ``loop_cfg`` is ``train``, ``collector_cfg`` is
    ``collector``. Uniformly random decisions are collected until ``train.init_random_frames`` in all
    (``frames_so_far`` counts those already collected before a resume). ``started_ray`` tells the
    caller to stop the Ray cluster it started.
    """
    random_left = max(0, int(loop_cfg.init_random_frames) - int(frames_so_far))
    common = dict(frames_per_batch=int(loop_cfg.frames_per_batch), total_frames=-1,
                  init_random_frames=random_left or None, exploration_type=ExplorationType.RANDOM)
    if collector_cfg.backend == "ray":
        from velcro_rl.training.ray_collection import make_ray_collector

        return make_ray_collector(env_fns, policy, collector_cfg, **common)
    if env_fns is not None:
        # Worker processes (collector.num_collectors, default 1) collect the next batches while the
        # learner updates the network.
        fns = env_fns if len(env_fns) > 1 else env_fns[0]
        return Collector(fns, policy, backend="process", num_collectors=len(env_fns), sync=False, **common), False
    return Collector(env, policy, device=device, **common), False


def worker_processes(collector) -> list:
    """The local worker processes of ``collector`` (none for an in-process or Ray collector)."""
    return list(getattr(collector, "procs", None) or [])
