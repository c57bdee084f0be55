"""Greedy, deterministic episodes of a Q-network or a scripted baseline on fixed geometries.

Shared by the training app (periodic validation) and the evaluation app (test cases). Episode ``j``
of a set always runs on ``geometries[j]`` with env seed ``seed + j``, whatever the number of worker
processes, so results are reproducible and comparable across runs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from velcro_rl.envs import spec as S
from velcro_rl.envs.geometry import geometry_to_dict
from velcro_rl.evaluation.metrics import EpisodeResult

MAX_DECISIONS = 1000
"""Safety cap on decisions per evaluation episode (the task's own limit is 200 primitives)."""


def record_from_rollout(td, index: int, geometry: Any) -> EpisodeResult:
    """One :class:`EpisodeResult` from a TorchRL rollout of one episode (time is the last dim)."""
    nxt = td.get("next")
    status = nxt.get(S.STATUS)[-1].reshape(-1).double()
    reward = nxt.get("reward").double().sum().item()
    decisions = int(td.shape[-1])
    macro = nxt.get("macro_steps", None)
    finish = int(macro.sum().item()) if macro is not None else decisions
    action = td.get("action", None)
    counts = None
    if action is not None:
        idx = action.argmax(-1) if action.shape[-1] == S.NUM_ACTIONS else action.reshape(-1).long()
        counts = torch.bincount(idx.reshape(-1), minlength=S.NUM_ACTIONS).tolist()
    return EpisodeResult(
        index=int(index),
        geometry=geometry_to_dict(geometry),
        success=bool(status[S.STATUS_SUCCESS] > 0.5),
        lost_hold=bool(status[S.STATUS_LOST_HOLD] > 0.5),
        finish_time=finish,
        episode_return=float(reward),
        peeled=float(status[S.STATUS_PEELED]),
        decisions=decisions,
        diverged=bool(status[S.STATUS_DIVERGED] > 0.5),
        action_counts=counts,
    )


def run_qnet_episodes(
    qnet,
    env_cfg,
    geometries: Sequence[Any],
    norm_state: dict | None,
    loader,
    seed: int,
    first_index: int = 0,
    progress: bool = False,
    desc: str = "eval",
    videos: dict | None = None,
) -> list[EpisodeResult]:
    """Greedy episodes of ``qnet`` on ``geometries`` (episode ``j``: seed ``seed + first_index + j``).

    Args:
        qnet: a :class:`velcro_rl.modules.QNetwork` (put in eval mode for the call, then restored).
        env_cfg: the training :class:`~velcro_rl.envs.torchrl_env.EnvConfig` (its ``name`` and
            ``num_workers`` are ignored).
        geometries: what ``loader`` accepts: ``Geometry`` objects or a registry name per episode.
        norm_state: the training env's frozen observation statistics.
        loader: ``loader(name_or_geometry, seed=None, **task_kwargs)``.
        seed: seed of the set's first episode.
        first_index: index of ``geometries[0]`` in the full set (for chunks run by workers).
        videos: ``{episode index: (mp4 path, title)}`` of episodes to record (:mod:`velcro_rl.evaluation.video`).
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from velcro_rl.envs.loaders import geometry_loader
    from velcro_rl.envs.torchrl_env import make_eval_env

    if not geometries:
        return []
    cfg = dataclasses.replace(env_cfg, seed=int(seed) + int(first_index), num_workers=1)
    primer = qnet.make_primer()
    load_one = geometry_loader(loader, cfg.task_kwargs)
    if videos:
        from velcro_rl.evaluation.video import recording_loader

        load_one = recording_loader(load_one, _videos_by_seed(videos, cfg.seed, first_index, len(geometries)))
    env = make_eval_env(
        cfg,
        list(geometries),
        norm_state=norm_state,
        policy_primers=[primer] if primer is not None else [],
        geometry_loader=load_one,
    )
    was_training = qnet.training
    qnet.eval()
    results = []
    bar = _bar(len(geometries), desc, progress)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for j, geometry in enumerate(geometries):
                td = env.rollout(MAX_DECISIONS, qnet.policy, break_when_any_done=True, auto_reset=True)
                gi = td.get("geometry_index", None)
                if gi is not None and int(gi.reshape(-1)[0]) != j:
                    raise RuntimeError(f"evaluation env played geometry {int(gi.reshape(-1)[0])}, expected {j}")
                results.append(record_from_rollout(td, first_index + j, geometry))
                if bar is not None:
                    bar.update(1)
    finally:
        qnet.train(was_training)
        env.close()
        if bar is not None:
            bar.close()
    return results


def make_baseline(name: str, seed: int, estimator: str | None = None):
    """A baseline policy (``geom_greedy``, ``open_loop``, ``tactile_greedy`` or ``vision_greedy``) for
    one episode; ``estimator``: the estimator file of tactile- or vision-greedy (None: the shipped one)."""
    from velcro_rl import baselines

    if name == "geom_greedy":
        return baselines.GeomGreedy()
    if name == "open_loop":
        return baselines.OpenLoop(seed=seed)
    if name == "tactile_greedy":
        from velcro_rl.baselines.tactile_greedy import TactileGreedy

        return TactileGreedy(_cached_estimator(estimator))
    if name == "vision_greedy":
        from velcro_rl.baselines.vision_greedy import VisionGreedy

        return VisionGreedy(_cached_vision_estimator(estimator))
    raise ValueError(f"unknown baseline {name!r}: expected geom_greedy, open_loop, tactile_greedy or vision_greedy")


@functools.lru_cache(maxsize=4)
def _cached_estimator(path: str | None):
    """One load per worker process and file (the policy keeps its own recurrent state)."""
    from velcro_rl.baselines.estimators.tactile import load_estimator
    from velcro_rl.baselines.tactile_greedy import DEFAULT_ESTIMATOR

    return load_estimator(path or DEFAULT_ESTIMATOR)[0]


@functools.lru_cache(maxsize=4)
def _cached_vision_estimator(path: str | None):
    """One load per worker process and file."""
    from velcro_rl.baselines.estimators.vision import load_vision_estimator
    from velcro_rl.baselines.vision_greedy import DEFAULT_VISION_ESTIMATOR

    return load_vision_estimator(path or DEFAULT_VISION_ESTIMATOR)[0]


def run_baseline_episodes(
    name: str,
    geometries: Sequence[Any],
    loader,
    seed: int,
    task_kwargs: dict | None = None,
    first_index: int = 0,
    progress: bool = False,
    videos: dict | None = None,
    estimator: str | None = None,
) -> list[EpisodeResult]:
    """Episodes of a baseline on the raw dm_control env (episode ``j``: seed ``seed + j``).

    ``videos``: ``{episode index: (mp4 path, title)}`` of episodes to record (:mod:`velcro_rl.evaluation.video`).
    """
    kwargs = dict(task_kwargs or {})
    if videos:
        from velcro_rl.evaluation.video import recording_loader

        loader = recording_loader(loader, _videos_by_seed(videos, int(seed) + int(first_index), first_index,
                                                          len(geometries)))
    if name == "geom_greedy":
        kwargs.setdefault("privileged", True)
    if name == "vision_greedy":  # the camera its estimator was trained on
        kwargs.setdefault("camera_size", _cached_vision_estimator(estimator).image_size)
    results = []
    bar = _bar(len(geometries), name, progress)
    for j, geometry in enumerate(geometries):
        episode_seed = int(seed) + int(first_index) + j
        env = loader(geometry, seed=episode_seed, **kwargs)
        policy = make_baseline(name, episode_seed, estimator)
        if hasattr(policy, "reset"):
            policy.reset()
        ts = env.reset()
        total, steps = 0.0, 0
        counts = [0] * S.NUM_ACTIONS
        while not ts.last():
            action = int(policy(ts))
            counts[action] += 1
            ts = env.step(action)
            total += float(ts.reward or 0.0)
            steps += 1
        status = np.asarray(ts.observation[S.STATUS], dtype=np.float64).reshape(-1)
        results.append(
            EpisodeResult(
                index=first_index + j,
                geometry=geometry_to_dict(geometry),
                success=bool(status[S.STATUS_SUCCESS] > 0.5),
                lost_hold=bool(status[S.STATUS_LOST_HOLD] > 0.5),
                finish_time=steps,
                episode_return=total,
                peeled=float(status[S.STATUS_PEELED]),
                decisions=steps,
                diverged=bool(status[S.STATUS_DIVERGED] > 0.5),
                action_counts=counts,
            )
        )
        if bar is not None:
            bar.update(1)
        close = getattr(env, "close", None)
        if close is not None:
            close()
    if bar is not None:
        bar.close()
    return results


def _videos_by_seed(videos: dict, first_seed: int, first_index: int, count: int) -> dict:
    """``{episode index: target}`` of a chunk -> ``{env seed: target}`` (episode ``i`` has seed
    ``first_seed + i - first_index``)."""
    return {first_seed + int(i) - first_index: target for i, target in videos.items()
            if first_index <= int(i) < first_index + count}


def chunks(n: int, workers: int) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` chunks of ``range(n)`` for ``workers`` processes."""
    workers = max(1, min(int(workers), n)) if n else 1
    size = math.ceil(n / workers) if n else 0
    return [(s, min(n, s + size)) for s in range(0, n, size)] if n else []


def _bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False, dynamic_ncols=True)
