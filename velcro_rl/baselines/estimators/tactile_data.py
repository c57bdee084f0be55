"""Training data for the boundary estimator: exploration episodes labelled with the true boundary.

Each episode draws a geometry from a named distribution (``train`` = case 3's, as the paper) and
runs a mixture of GeomGreedy (privileged) and uniformly random primitives: with probability
``p_random`` per move a random primitive, ``p_random`` drawn per episode uniformly from
``[0, max_random]``. GeomGreedy peels whole strips, the random moves disturb the flap and lose
holds, so every peeled extent and many flap states are seen (the paper used 1000 such
trajectories).

Dataset format (one ``torch.save`` file, ``format = "velcro_rl.boundary_dataset/1"``); ``N``
episodes, ``T = max_actions + 1`` (the reset, then one entry per move), padded:

=================  ====================  ====================================================
key                shape / type          meaning
=================  ====================  ====================================================
``features``       float32 [N, T, F]     :func:`~velcro_rl.baselines.estimators.tactile.step_features`:
                                         tactile [15x12] of the move, gripper pose [6] after it,
                                         one-hot of the move (zeros at the reset)
``offset_cm``      float32 [N, T, 3]     true boundary point minus grasp point, cm (world frame)
``normal``         float32 [N, T, 3]     true outward surface normal at the boundary
``direction``      float32 [N, T, 3]     true tangent toward the attached part
``mask``           bool [N, T]           entry exists (episode still running)
``lengths``        int64 [N]             entries per episode
``p_random``       float32 [N]           the episode's share of random moves
``geometries``     list of dict          each episode's geometry (``Geometry`` fields)
``outcomes``       list of str           SUCCESS / LOST_HOLD / DIVERGED / TIME_LIMIT
``config``         dict                  how the data was made (env, seed, max_random, ...)
=================  ====================  ====================================================
"""

from __future__ import annotations

from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch

from velcro_rl.baselines.estimators.tactile import (
    FEATURES,
    read_format_file,
    step_features,
)
from velcro_rl.envs import spec
from velcro_rl.envs.geometry import geometry_to_dict

FORMAT = "velcro_rl.boundary_dataset/1"


def _labels(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    point, normal, direction = (np.asarray(observation[k], np.float64) for k in spec.PRIVILEGED_KEYS)
    grasp = np.asarray(observation[spec.POSITION][:3], np.float64)
    return 100.0 * (point - grasp), normal, direction


def exploration_steps(env, episode_seed: int, max_random: float):
    """Runs one exploration episode on ``env`` (a privileged velcro env, reset here): GeomGreedy with
    each move replaced, with probability ``p_random`` (drawn per episode from ``[0, max_random]``),
    by a uniformly random primitive. Yields ``(timestep, previous_action, p_random)`` at the reset
    (``previous_action`` None) and after every move."""
    from velcro_rl.baselines import GeomGreedy

    rng = np.random.default_rng(episode_seed)
    p_random = float(rng.uniform(0.0, max_random))
    greedy = GeomGreedy()
    ts, action = env.reset(), None
    while True:
        yield ts, action, p_random
        if ts.last():
            return
        greedy_action = greedy(ts)  # called every move so its flap-length tracking stays current
        action = int(rng.integers(spec.NUM_ACTIONS)) if rng.random() < p_random else int(greedy_action)
        ts = env.step(action)


def collect_episode(env, episode_seed: int, max_random: float) -> dict:
    """One labelled exploration episode on ``env`` (a privileged velcro env, reset here)."""
    features, offsets, normals, directions = [], [], [], []
    p_random = 0.0
    for ts, action, p_random in exploration_steps(env, episode_seed, max_random):
        obs = ts.observation
        features.append(step_features(obs[spec.TACTILE], obs[spec.POSITION], action))
        offset, normal, direction = _labels(obs)
        offsets.append(offset), normals.append(normal), directions.append(direction)
    return {"features": np.stack(features), "offset_cm": np.stack(offsets), "normal": np.stack(normals),
            "direction": np.stack(directions), "p_random": p_random,
            "geometry": geometry_to_dict(env.task.geometry), "outcome": env.task.outcome.name}


def _collect_chunk(payload: dict) -> list[dict]:
    """Worker body: episodes ``payload["indices"]`` (episode ``i`` uses seed ``seed + i``) of
    ``payload["episode_fn"](env, episode_seed, max_random, **payload["episode_kwargs"])``."""
    torch.set_num_threads(1)
    from velcro_rl.envs import load

    out = []
    for i in payload["indices"]:
        env = load(payload["env"], seed=payload["seed"] + i, privileged=True, **payload["task_kwargs"])
        out.append(payload["episode_fn"](env, payload["seed"] + i, payload["max_random"], **payload["episode_kwargs"]))
        env.close()
    return out


def collect_rows(episode_fn, episodes: int, env: str = "train", seed: int = 0, max_random: float = 0.5,
                 workers: int = 1, progress: bool = True, task_kwargs: dict | None = None,
                 episode_kwargs: dict | None = None) -> list[dict]:
    """``[episode_fn(env, seed + i, max_random, **episode_kwargs) for i in range(episodes)]`` on fresh
    privileged envs, in ``workers`` processes (a module-level ``episode_fn``), in episode order."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    if not 0.0 <= max_random <= 1.0:
        raise ValueError(f"max_random must lie in [0, 1], got {max_random!r}")
    chunk = 5
    payloads = [{"indices": list(range(i, min(i + chunk, episodes))), "env": env, "seed": int(seed),
                 "max_random": float(max_random), "task_kwargs": dict(task_kwargs or {}),
                 "episode_fn": episode_fn, "episode_kwargs": dict(episode_kwargs or {})}
                for i in range(0, episodes, chunk)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=episodes, desc="collecting", unit="ep", dynamic_ncols=True)
    results: dict[int, list[dict]] = {}
    if workers <= 1:
        for k, p in enumerate(payloads):
            results[k] = _collect_chunk(p)
            if bar is not None:
                bar.update(len(p["indices"]))
    else:
        with get_context("spawn").Pool(workers) as pool:
            for k, chunk_out in enumerate(pool.imap(_collect_chunk, payloads)):
                results[k] = chunk_out
                if bar is not None:
                    bar.update(len(chunk_out))
    if bar is not None:
        bar.close()
    return [row for k in sorted(results) for row in results[k]]


def collect_dataset(episodes: int, env: str = "train", seed: int = 0, max_random: float = 0.5,
                    workers: int = 1, progress: bool = True, task_kwargs: dict | None = None) -> dict:
    """``episodes`` labelled episodes (see the module docstring), collected by ``workers`` processes."""
    rows = collect_rows(collect_episode, episodes, env=env, seed=seed, max_random=max_random, workers=workers,
                        progress=progress, task_kwargs=task_kwargs)
    return pack(rows, {"env": env, "seed": int(seed), "max_random": float(max_random), "episodes": int(episodes),
                       "task_kwargs": dict(task_kwargs or {})})


def pack(rows: list[dict], config: dict) -> dict:
    """Pad episode rows into the dataset layout of the module docstring."""
    n, t = len(rows), max(len(r["features"]) for r in rows)
    data = {"format": FORMAT, "features": torch.zeros(n, t, FEATURES), "offset_cm": torch.zeros(n, t, 3),
            "normal": torch.zeros(n, t, 3), "direction": torch.zeros(n, t, 3),
            "mask": torch.zeros(n, t, dtype=torch.bool), "lengths": torch.zeros(n, dtype=torch.long),
            "p_random": torch.tensor([r["p_random"] for r in rows], dtype=torch.float32),
            "geometries": [r["geometry"] for r in rows], "outcomes": [r["outcome"] for r in rows],
            "config": dict(config)}
    for i, r in enumerate(rows):
        k = len(r["features"])
        data["lengths"][i] = k
        data["mask"][i, :k] = True
        for key in ("features", "offset_cm", "normal", "direction"):
            data[key][i, :k] = torch.as_tensor(np.asarray(r[key]), dtype=torch.float32)
    return data


def save_dataset(data: dict, path: str | Path) -> Path:
    """Write a dataset (``torch.save``, creating the folder); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, path)
    return path


def load_dataset(path: str | Path) -> dict:
    """A dataset saved by :func:`save_dataset`; a clear error for anything else."""
    return read_format_file(path, FORMAT, "boundary dataset")


def split(data: dict, held_out: float, seed: int = 0) -> tuple[dict, dict]:
    """Episode-level train / held-out split (geometries never shared between the two)."""
    n = int(data["features"].shape[0])
    k = max(1, int(round(held_out * n))) if held_out > 0 else 0
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    test_idx, train_idx = order[:k], order[k:]
    tensors = ("features", "offset_cm", "normal", "direction", "mask", "lengths", "p_random")

    def take(idx):
        return {key: data[key][idx] for key in tensors}

    return take(train_idx), take(test_idx)
