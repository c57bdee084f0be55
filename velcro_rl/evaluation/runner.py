"""The evaluation job behind ``python -m velcro_rl.evaluate``: greedy episodes on a fixed test set.

Runs a trained checkpoint or a scripted baseline greedily and deterministically on a fixed test
set (``velcro_rl.envs.test_set(case)``, optionally only its first N geometries), over parallel
worker processes if asked, and writes one JSON file with the per-episode results and the paper's
summary (success rate ``eta``, mean finish time ``t_f`` over successes, mean return ``G``,
5-bin peeled-fraction histogram)::

    python -m velcro_rl.evaluate checkpoint=outputs/2026-12-12/01-02-03 case=1 episodes=100 workers=2
    python -m velcro_rl.evaluate agent=open_loop case=1 episodes=100
    python -m velcro_rl.evaluate agent=geom_greedy case=3
    python -m velcro_rl.evaluate -m agent=open_loop,geom_greedy case=1,2,3

Episode ``j`` always runs on geometry ``j`` with env seed ``seed + j``, so the numbers do not
depend on the number of workers. The last stdout line is the summary as one JSON object.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from velcro_rl.baselines.estimators.tactile import load_estimator
from velcro_rl.baselines.tactile_greedy import DEFAULT_ESTIMATOR
from velcro_rl.envs import test_set
from velcro_rl.envs.geometry import geometries_from_json
from velcro_rl.envs.loaders import resolve_loader
from velcro_rl.envs.torchrl_env import EnvConfig
from velcro_rl.evaluation.config import BASELINE_AGENTS, ESTIMATOR_AGENTS, EvaluateConfig
from velcro_rl.evaluation.metrics import EpisodeResult, summarize
from velcro_rl.evaluation.rollouts import chunks, run_baseline_episodes, run_qnet_episodes
from velcro_rl.modules import build_q_network
from velcro_rl.modules.config import QNetConfig
from velcro_rl.utils.checkpoint import atomic_write_text, latest_checkpoint, load_checkpoint
from velcro_rl.utils.structured import to_dataclass

log = logging.getLogger("velcro_rl.evaluate")


# ------------------------------------------------------------------------------------- workers
def _qnet_chunk(payload: dict) -> list[dict]:
    """Worker body: rebuild the Q-network from its config/state and run a chunk of episodes."""
    torch.set_num_threads(1)
    qnet = build_q_network(to_dataclass(QNetConfig, payload["qnet_cfg"]))
    qnet.load_state_dict(payload["qnet_state"])
    env_cfg = to_dataclass(EnvConfig, payload["env_cfg"])
    results = run_qnet_episodes(
        qnet,
        env_cfg,
        payload["geometries"],
        payload["norm_state"],
        resolve_loader(payload["env_factory"]),
        seed=payload["seed"],
        first_index=payload["first_index"],
        progress=payload.get("progress", False),
        desc=payload.get("desc", "eval"),
        videos=payload.get("videos"),
    )
    return [r.to_dict() for r in results]


def _baseline_chunk(payload: dict) -> list[dict]:
    """Worker body for a scripted baseline."""
    torch.set_num_threads(1)  # the estimators' networks: one thread per worker on shared cores
    results = run_baseline_episodes(
        payload["agent"],
        payload["geometries"],
        resolve_loader(payload["env_factory"]),
        seed=payload["seed"],
        task_kwargs=payload["task_kwargs"],
        first_index=payload["first_index"],
        progress=payload.get("progress", False),
        videos=payload.get("videos"),
        estimator=payload.get("estimator"),
    )
    return [r.to_dict() for r in results]


def _run_chunks(fn, base: dict, geometries: Sequence[Any], workers: int, progress: bool) -> list[EpisodeResult]:
    parts = chunks(len(geometries), workers)
    payloads = [
        {**base, "geometries": list(geometries[a:b]), "first_index": a, "progress": progress and i == 0}
        for i, (a, b) in enumerate(parts)
    ]
    if len(payloads) <= 1:
        rows = [row for p in payloads for row in fn(p)]
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(len(payloads), mp_context=mp.get_context("spawn")) as pool:
            rows = [row for out in pool.map(fn, payloads) for row in out]
    results = [EpisodeResult.from_dict(r) for r in rows]
    results.sort(key=lambda r: r.index)
    return results


# ------------------------------------------------------------------------------------- API
def evaluate_checkpoint(
    checkpoint: str | os.PathLike,
    geometries: Sequence[Any],
    workers: int = 1,
    seed: int = 0,
    env_factory: str | None = None,
    progress: bool = False,
    videos: dict | None = None,
) -> tuple[list[EpisodeResult], dict]:
    """Greedy episodes of a trained checkpoint on ``geometries``.

    ``videos``: ``{episode index: (mp4 path, title)}`` to record. Returns ``(results, info)`` where
    ``info`` describes the checkpoint (path, agent, env, counters).
    """
    state, ckpt_dir = load_checkpoint(checkpoint)
    cfg = state["config"]
    env_cfg = dict(cfg["env"])
    env_cfg["num_workers"] = 1
    base = {
        "qnet_cfg": cfg["agent"]["qnet"],
        "qnet_state": state["qnet"],
        "env_cfg": env_cfg,
        "norm_state": state["norm_state"],
        "env_factory": env_factory if env_factory is not None else cfg.get("env_factory"),
        "seed": int(seed),
        "desc": cfg["agent"]["name"],
        "videos": dict(videos or {}),
    }
    results = _run_chunks(_qnet_chunk, base, geometries, workers, progress)
    info = {
        "checkpoint": str(ckpt_dir),
        "agent": cfg["agent"]["name"],
        "obs": cfg["env"]["obs"],
        "tau": cfg["env"]["tau"],
        "train_env": cfg["env"]["name"],
        "counters": state.get("counters"),
        "exp_name": state.get("exp_name"),
    }
    return results, info


def evaluate_baseline(
    agent: str,
    geometries: Sequence[Any],
    workers: int = 1,
    seed: int = 0,
    env_factory: str | None = None,
    task_kwargs: dict | None = None,
    progress: bool = False,
    videos: dict | None = None,
    estimator: str | None = None,
) -> list[EpisodeResult]:
    """Episodes of a baseline (``geom_greedy`` / ``open_loop`` / ``tactile_greedy`` / ``vision_greedy``)
    on the raw dm_control env.

    ``videos``: ``{episode index: (mp4 path, title)}`` to record. ``estimator``: the estimator file
    of tactile- or vision-greedy (None: the shipped one)."""
    if agent not in BASELINE_AGENTS:
        raise ValueError(f"agent must be one of {BASELINE_AGENTS}, got {agent!r}")
    if agent in ESTIMATOR_AGENTS:  # fail here, not in every worker, on a missing or wrong file
        estimator = str(estimator_file(agent, estimator))
    base = {"agent": agent, "env_factory": env_factory, "seed": int(seed), "task_kwargs": dict(task_kwargs or {}),
            "videos": dict(videos or {}), "estimator": estimator}
    return _run_chunks(_baseline_chunk, base, geometries, workers, progress)


def estimator_file(agent: str, path: str | None) -> Path:
    """The estimator file that ``agent`` (tactile- or vision-greedy) would use, checked by loading it:
    ``path``, or the shipped one."""
    if agent == "tactile_greedy":
        load, default = load_estimator, DEFAULT_ESTIMATOR
    else:  # torchvision (the vision extra) is imported only here
        from velcro_rl.baselines.estimators.vision import load_vision_estimator as load
        from velcro_rl.baselines.vision_greedy import DEFAULT_VISION_ESTIMATOR as default
    file = Path(path) if path else default
    load(file)
    return file


def test_geometries(case: int, episodes: int | None = None) -> list:
    """The first ``episodes`` geometries of test case ``case`` (all when ``None``)."""
    geometries = list(test_set(int(case)))
    return geometries if episodes is None else geometries[: int(episodes)]


test_geometries.__test__ = False  # not a pytest test


def _video_targets(cfg, count: int, default_dir: Path, label: str, set_name: str) -> dict:
    """``{episode index: (path, title)}`` for the first ``cfg.video`` episodes of the set ``set_name``."""
    folder = Path(cfg.video_dir) if cfg.video_dir else default_dir
    return {i: (folder / f"{set_name}_episode{i:03d}.mp4", f"{label}  {set_name}  episode {i}")
            for i in range(min(int(cfg.video), count))}


def _geometry_set(cfg) -> tuple[list, str]:
    """``(geometries, set name)``: the first ``cfg.episodes`` of the ``cfg.geometries`` file (named by
    its stem), else of test case ``cfg.case`` (``case<n>``)."""
    if cfg.geometries:
        geometries = geometries_from_json(cfg.geometries)
        return (geometries if cfg.episodes is None else geometries[: int(cfg.episodes)]), Path(cfg.geometries).stem
    return test_geometries(cfg.case, cfg.episodes), f"case{int(cfg.case)}"


def run(cfg: DictConfig | EvaluateConfig, output_dir: str | None = None) -> dict:
    """Run the evaluation described by an :class:`EvaluateConfig`; write and return the report."""
    torch.set_num_threads(1)
    cfg = OmegaConf.merge(OmegaConf.structured(EvaluateConfig), cfg)
    if not cfg.checkpoint and (cfg.agent is None or cfg.agent.name not in BASELINE_AGENTS):
        raise ValueError(
            "give checkpoint=<run dir> (a trained agent) or agent=geom_greedy|open_loop|tactile_greedy|vision_greedy "
            "(a baseline)"
        )
    baseline = cfg.agent is not None and cfg.agent.name in BASELINE_AGENTS
    if baseline and cfg.checkpoint and cfg.agent.name not in ESTIMATOR_AGENTS:
        raise ValueError(f"agent={cfg.agent.name} takes no checkpoint (checkpoint= is a trained agent's run, or "
                         f"the estimator file of tactile_greedy or vision_greedy): drop one of the two")
    if cfg.episodes is not None and int(cfg.episodes) < 1:
        raise ValueError("episodes must be >= 1 (or null for the whole set)")
    if int(cfg.video) < 0:
        raise ValueError("video must be >= 0 (the number of episodes to record)")
    geometries, set_name = _geometry_set(cfg)
    t0 = time.monotonic()
    if cfg.checkpoint and not baseline:
        ckpt = latest_checkpoint(cfg.checkpoint)
        run_dir = ckpt.parent.parent if ckpt is not None else Path(cfg.checkpoint)
        videos = _video_targets(cfg, len(geometries), run_dir / "videos", Path(cfg.checkpoint).name, set_name)
        results, info = evaluate_checkpoint(
            cfg.checkpoint, geometries, workers=cfg.workers, seed=cfg.seed,
            env_factory=cfg.env_factory, progress=cfg.progress, videos=videos,
        )
        default_out = Path(info["checkpoint"]).parent.parent / "eval" / f"{set_name}.json"
    else:
        name = cfg.agent.name
        videos = _video_targets(cfg, len(geometries), Path(output_dir or os.getcwd()) / "videos", name, set_name)
        task_kwargs = OmegaConf.to_container(cfg.env.task_kwargs, resolve=True)
        results = evaluate_baseline(
            name, geometries, workers=cfg.workers, seed=cfg.seed, env_factory=cfg.env_factory,
            task_kwargs=task_kwargs, progress=cfg.progress, videos=videos, estimator=cfg.checkpoint,
        )
        # the environment's overrides (``+env.task_kwargs.grip_force=40``): a report must say what it measured
        info = {"agent": name, "task_kwargs": task_kwargs}
        if name in ESTIMATOR_AGENTS:
            info["estimator"] = str(estimator_file(name, cfg.checkpoint))
        default_out = Path(output_dir or os.getcwd()) / f"eval_{name}_{set_name}.json"
    seconds = time.monotonic() - t0
    summary = summarize(results)
    report = {
        **info,
        "case": None if cfg.geometries else int(cfg.case),  # explicit geometries are no test case
        **({"geometries": str(cfg.geometries)} if cfg.geometries else {}),
        "episodes_requested": cfg.episodes,
        "seed": int(cfg.seed),
        "workers": int(cfg.workers),
        "seconds": seconds,
        "summary": summary,
        "videos": [str(path) for path, _ in videos.values()],
        "episodes": [r.to_dict() for r in results],
    }
    out = Path(cfg.output) if cfg.output else default_out
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(report, indent=1, default=str))
    report["output"] = str(out)
    return report
