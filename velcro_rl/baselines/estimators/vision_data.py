"""Training images for the vision estimator: camera frames of exploration episodes, labelled with the
true boundary.

The episodes are the tactile estimator's (:func:`~velcro_rl.baselines.estimators.tactile_data.exploration_steps`:
GeomGreedy mixed with random primitives, so every peeled extent is seen); after each move, with
probability ``image_rate``, the fixed camera's RGB-D image is kept (the paper: 4532 images from 1000
geometries, about 4.5 per episode). The episode's final step is never kept (after a success there
is no boundary left to see).

Dataset format (one ``torch.save`` file, ``format = "velcro_rl.vision_dataset/1"``), ``M`` images
of side ``S``:

==============  ====================  ===========================================================
key             shape / type          meaning
==============  ====================  ===========================================================
``rgb``         uint8 [M, 3, S, S]    camera colour (``VelcroPhysics.rgbd`` times 255)
``depth``       float16 [M, 1, S, S]  camera depth (m, clipped at ``RGBD_MAX_DEPTH``)
``point_cm``    float32 [M, 3]        true boundary point, world frame, cm
``normal``      float32 [M, 3]        true outward surface normal at the boundary
``direction``   float32 [M, 3]        true tangent toward the attached part
``episode``     int64 [M]             the image's episode (index into ``geometries``)
``move``        int64 [M]             moves made before the image (0 = at the reset)
``peeled``      float32 [M]           peeled fraction when the image was taken
``geometries``  list of dict          each episode's geometry (``Geometry`` fields)
``outcomes``    list of str           each episode's outcome
``config``      dict                  how the data was made (env, seed, image_size, image_rate, ...)
==============  ====================  ===========================================================
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from velcro_rl.baselines.estimators.tactile import read_format_file
from velcro_rl.baselines.estimators.tactile_data import (
    collect_rows,
    exploration_steps,
    save_dataset,
)
from velcro_rl.envs import spec
from velcro_rl.envs.geometry import geometry_to_dict

FORMAT = "velcro_rl.vision_dataset/1"
LABELS = ("point_cm", "normal", "direction")


def collect_image_episode(env, episode_seed: int, max_random: float, image_size: int = 96,
                          image_rate: float = 0.04) -> dict:
    """The kept camera frames of one exploration episode on ``env`` (privileged, reset here)."""
    keep = np.random.default_rng([int(episode_seed), 1])  # apart from the exploration's own stream
    rows: dict[str, list] = {k: [] for k in ("rgb", "depth", "point_cm", "normal", "direction", "move", "peeled")}
    p_random = 0.0
    for move, (ts, _, p_random) in enumerate(exploration_steps(env, episode_seed, max_random)):
        if ts.last() or keep.random() >= image_rate:
            continue
        image = env.physics.rgbd(int(image_size))
        rows["rgb"].append(np.round(image[:3] * 255.0).astype(np.uint8))
        rows["depth"].append(image[3:].astype(np.float16))
        obs = ts.observation
        rows["point_cm"].append(100.0 * np.asarray(obs[spec.BOUNDARY_POINT], np.float64))
        rows["normal"].append(np.asarray(obs[spec.BOUNDARY_NORMAL], np.float64))
        rows["direction"].append(np.asarray(obs[spec.BOUNDARY_DIRECTION], np.float64))
        rows["move"].append(move)
        rows["peeled"].append(env.physics.peeled_fraction())
    return {**rows, "p_random": p_random, "geometry": geometry_to_dict(env.task.geometry),
            "outcome": env.task.outcome.name}


def collect_image_dataset(episodes: int, env: str = "train", seed: int = 0, max_random: float = 0.5,
                          workers: int = 1, progress: bool = True, task_kwargs: dict | None = None,
                          image_size: int = 96, image_rate: float = 0.04) -> dict:
    """Camera frames of ``episodes`` exploration episodes (see the module docstring)."""
    if not 0.0 < image_rate <= 1.0:
        raise ValueError(f"image_rate must lie in (0, 1], got {image_rate!r}")
    rows = collect_rows(collect_image_episode, episodes, env=env, seed=seed, max_random=max_random,
                        workers=workers, progress=progress, task_kwargs=task_kwargs,
                        episode_kwargs={"image_size": int(image_size), "image_rate": float(image_rate)})
    config = {"env": env, "seed": int(seed), "max_random": float(max_random), "episodes": int(episodes),
              "task_kwargs": dict(task_kwargs or {}), "image_size": int(image_size), "image_rate": float(image_rate)}
    return pack_images(rows, config)


def pack_images(rows: list[dict], config: dict) -> dict:
    """Stack episode rows into the dataset layout of the module docstring."""
    size = int(config["image_size"])
    data = {"format": FORMAT, "geometries": [r["geometry"] for r in rows], "outcomes": [r["outcome"] for r in rows],
            "config": dict(config)}
    episode = [i for i, r in enumerate(rows) for _ in r["move"]]
    if not episode:
        raise ValueError("no image was kept: raise image_rate or the number of episodes")
    data["rgb"] = torch.from_numpy(np.stack([x for r in rows for x in r["rgb"]])).reshape(-1, 3, size, size)
    data["depth"] = torch.from_numpy(np.stack([x for r in rows for x in r["depth"]])).reshape(-1, 1, size, size)
    for key in LABELS:
        data[key] = torch.tensor(np.array([x for r in rows for x in r[key]]), dtype=torch.float32)
    data["episode"] = torch.tensor(episode, dtype=torch.long)
    data["move"] = torch.tensor([m for r in rows for m in r["move"]], dtype=torch.long)
    data["peeled"] = torch.tensor([p for r in rows for p in r["peeled"]], dtype=torch.float32)
    return data


def images(data: dict, index=slice(None)) -> torch.Tensor:
    """[n, 4, S, S] float32 estimator input (RGB in [0, 1], depth in m) of the dataset's ``index``."""
    return torch.cat([data["rgb"][index].float() / 255.0, data["depth"][index].float()], dim=1)


save_image_dataset = save_dataset
"""Write a dataset (``torch.save``, creating the folder)."""


def load_image_dataset(path: str | Path) -> dict:
    """A dataset saved by :func:`save_image_dataset`; a clear error for anything else."""
    return read_format_file(path, FORMAT, "vision dataset")


def split_images(data: dict, held_out: float, seed: int = 0) -> tuple[dict, dict]:
    """Episode-level train / held-out split: no geometry has images on both sides."""
    n = len(data["geometries"])
    k = max(1, int(round(held_out * n))) if held_out > 0 else 0
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    test_episodes = torch.zeros(n, dtype=torch.bool)
    test_episodes[order[:k]] = True
    test = test_episodes[data["episode"]]
    keys = ("rgb", "depth", *LABELS, "episode", "move", "peeled")
    return {key: data[key][~test] for key in keys}, {key: data[key][test] for key in keys}
