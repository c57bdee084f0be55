"""Estimator application: collect labelled exploration episodes, fit the boundary estimator, save it.

    python -m velcro_rl.baselines.train_estimator kind=tactile                  # the paper: 1000 episodes
    python -m velcro_rl.baselines.train_estimator kind=tactile data.episodes=50 fit.epochs=5   # a quick look
    python -m velcro_rl.baselines.train_estimator kind=tactile data.load=<dataset.pt>        # reuse data

Writes into the run directory (``outputs/estimator/<date>/<time>`` by default): ``dataset.pt`` (format
in :mod:`velcro_rl.baselines.estimators.tactile_data`), ``estimator.pt`` (weights, normaliser, and how it was
made), and ``summary.json`` with the held-out errors (boundary position in cm, normal and direction
in degrees). ``evaluate agent=tactile_greedy checkpoint=<run dir>/estimator.pt`` then runs the
baseline on it.

``kind=vision`` (the paper's vision-greedy) does the same with camera frames of the exploration
episodes (format in :mod:`velcro_rl.baselines.estimators.vision_data`, ``data.image_size`` pixels, a frame kept
after each move with probability ``data.image_rate``) and a ResNet-18 on RGB-D
(:mod:`velcro_rl.baselines.estimators.vision`); ``evaluate agent=vision_greedy checkpoint=<run dir>/estimator.pt``
runs it. It needs torchvision (the ``vision`` extra, which ``scripts/run.sh`` installs).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from velcro_rl.baselines.estimators import tactile_data as data_lib
from velcro_rl.baselines.estimators.tactile import (
    BoundaryEstimator,
    boundary_errors,
    boundary_loss,
    prediction_errors,
)
from velcro_rl.utils.resources import conf_dir

log = logging.getLogger("velcro_rl.train_estimator")
CONF_DIR = conf_dir()
KINDS = ("tactile", "vision")
LR_SCHEDULES = ("constant", "cosine")


@dataclass
class DataConfig:
    """Exploration data: ``episodes`` on ``env`` (seeds ``seed + i``), ``max_random`` the largest
    per-episode share of random moves, ``workers`` collector processes, ``max_actions`` the episode
    length (None: the task's 200); ``load`` reuses a saved dataset instead. ``kind=vision`` only:
    ``image_size`` the camera frames' side (pixels), ``image_rate`` the chance that the frame after a
    move is kept (0.04: about 4.4 frames per episode, the paper's 4532 from 1000)."""

    episodes: int = 1000
    env: str = "train"
    seed: int = 10_000
    max_random: float = 0.5
    workers: int = 2
    max_actions: Optional[int] = None
    load: Optional[str] = None
    image_size: int = 96
    image_rate: float = 0.04


@dataclass
class FitConfig:
    """Supervised fit: Adam (tactile: whole episodes as sequences; vision: single frames),
    ``held_out`` share of the episodes kept for the errors; ``epochs`` None = 40 (tactile) or 25
    (vision); ``lr_schedule`` ``constant`` or ``cosine`` (the rate falls from ``lr`` along half a
    cosine, epoch by epoch, to 1 % of it in the last epoch), None = constant (tactile) or cosine
    (vision: at a constant rate its held-out error swung between 6 and 15 cm over the last ten of
    15 epochs; 25 cosine epochs end at 4.0 cm, 16 and 16 degrees, pretrained/README.md);
    ``threads`` torch's CPU threads for the fit."""

    epochs: Optional[int] = None
    batch_size: int = 32
    lr: float = 1e-3
    lr_schedule: Optional[str] = None
    hidden: int = 128
    held_out: float = 0.1
    seed: int = 0
    max_grad_norm: float = 5.0
    threads: int = 1

    def __post_init__(self) -> None:
        if self.lr_schedule is not None and self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"fit.lr_schedule must be one of {LR_SCHEDULES} (or null: the kind's default), "
                             f"got {self.lr_schedule!r}")


@dataclass
class EstimatorAppConfig:
    kind: str = "tactile"
    data: DataConfig = field(default_factory=DataConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")


ConfigStore.instance().store(name="estimator_schema", node=EstimatorAppConfig)
DEFAULT_EPOCHS = {"tactile": 40, "vision": 25}
DEFAULT_LR_SCHEDULE = {"tactile": "constant", "vision": "cosine"}


def _epoch_count(cfg: FitConfig, kind: str) -> int:
    return int(cfg.epochs if cfg.epochs is not None else DEFAULT_EPOCHS[kind])


def _learning_rate(cfg: FitConfig, kind: str, epoch: int) -> float:
    """The rate of 0-based ``epoch`` under ``cfg.lr_schedule`` (see :class:`FitConfig`)."""
    schedule = cfg.lr_schedule if cfg.lr_schedule is not None else DEFAULT_LR_SCHEDULE[kind]
    if schedule == "constant":
        return float(cfg.lr)
    last = max(1, _epoch_count(cfg, kind) - 1)
    floor = 0.01
    return float(cfg.lr) * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * min(epoch, last) / last)))


def _epochs(cfg: FitConfig, progress: bool, kind: str):
    epochs = range(_epoch_count(cfg, kind))
    if progress:
        from tqdm.auto import tqdm

        epochs = tqdm(epochs, desc="fitting", unit="epoch", dynamic_ncols=True)
    return epochs


def _held_out_text(row: dict) -> str:
    if "held_out_position_cm_median" not in row:
        return ""
    return (f", held-out medians: position {row['held_out_position_cm_median']:.2f} cm, normal "
            f"{row['held_out_normal_deg_median']:.1f} deg, direction {row['held_out_direction_deg_median']:.1f} deg")


def _show(epochs, row: dict) -> None:
    if hasattr(epochs, "set_postfix"):
        epochs.set_postfix(loss=f"{row['train_loss']:.3g}",
                           pos_cm=f"{row.get('held_out_position_cm_median', float('nan')):.2f}")


def fit_estimator(train: dict, held_out: dict | None, cfg: FitConfig,
                  progress: bool = False) -> tuple[BoundaryEstimator, dict]:
    """Fit a :class:`BoundaryEstimator` on ``train`` (split layout of
    :func:`~velcro_rl.baselines.estimators.tactile_data.split`); returns it and the loss history with the
    held-out errors."""
    torch.manual_seed(cfg.seed)
    mask = train["mask"]
    valid = train["features"][mask]
    mean, std = valid.mean(0), valid.std(0).clamp_min(1e-3)
    model = BoundaryEstimator(hidden=cfg.hidden, mean=mean, std=std)

    def batch_loss(idx):
        t = int(train["lengths"][idx].max())
        pred, _ = model(train["features"][idx, :t])
        return boundary_loss(pred, train["offset_cm"][idx, :t], train["normal"][idx, :t],
                             train["direction"][idx, :t], train["mask"][idx, :t])

    has_held_out = held_out is not None and held_out["features"].shape[0] > 0
    return _fit(model, int(train["features"].shape[0]), batch_loss,
                (lambda: boundary_errors(model, held_out)) if has_held_out else None, cfg, "tactile", progress)


def fit_vision_estimator(train: dict, held_out: dict | None, cfg: FitConfig, image_size: int,
                         progress: bool = False) -> tuple:
    """Fit a :class:`~velcro_rl.baselines.estimators.vision.VisionEstimator` on ``train`` (split layout of
    :func:`~velcro_rl.baselines.estimators.vision_data.split_images`); returns it and the loss history with the
    held-out errors."""
    from velcro_rl.baselines.estimators.vision import VisionEstimator
    from velcro_rl.baselines.estimators.vision_data import images

    torch.manual_seed(cfg.seed)
    n = int(train["rgb"].shape[0])
    sample = images(train, torch.randperm(n, generator=torch.Generator().manual_seed(cfg.seed))[:512])
    mean, std = sample.mean((0, 2, 3)), sample.std((0, 2, 3)).clamp_min(1e-3)
    model = VisionEstimator(image_size=image_size, mean=mean, std=std)

    def batch_loss(idx):
        if len(idx) < 2:  # batch normalisation needs two
            return None
        return boundary_loss(model(images(train, idx)), train["point_cm"][idx], train["normal"][idx],
                             train["direction"][idx], torch.ones(len(idx), dtype=torch.bool))

    has_held_out = held_out is not None and held_out["rgb"].shape[0] > 0
    return _fit(model, n, batch_loss, (lambda: vision_errors(model, held_out)) if has_held_out else None,
                cfg, "vision", progress)


def _fit(model, n: int, batch_loss, held_out_errors, cfg: FitConfig, kind: str, progress: bool):
    """Adam over shuffled batches of the ``n`` training items: ``batch_loss(indices)`` (None skips a
    batch), ``held_out_errors()`` after each epoch (None: no held-out data). Returns the model (eval
    mode) and ``{"history": [per-epoch rows], "held_out_errors": the final model's}``."""
    opt = torch.optim.Adam(model.parameters(), lr=_learning_rate(cfg, kind, 0))
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    epochs = _epochs(cfg, progress, kind)
    for epoch in epochs:
        lr = _learning_rate(cfg, kind, epoch)
        for group in opt.param_groups:
            group["lr"] = lr
        model.train()
        order = torch.randperm(n, generator=gen)
        total, batches = 0.0, 0
        for i in range(0, n, int(cfg.batch_size)):
            loss = batch_loss(order[i:i + int(cfg.batch_size)])
            if loss is None:
                continue
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            opt.step()
            total, batches = total + loss.item(), batches + 1
        row = {"epoch": epoch + 1, "lr": lr, "train_loss": total / max(1, batches)}
        if held_out_errors is not None:
            model.eval()
            row.update({f"held_out_{k}": v for k, v in held_out_errors().items()})
        history.append(row)
        _show(epochs, row)
        log.info("epoch %d: lr %.3g, train loss %.4g%s", row["epoch"], lr, row["train_loss"], _held_out_text(row))
    model.eval()
    if history and held_out_errors is not None:  # the last epoch's errors are the final model's
        errors = {k[len("held_out_"):]: v for k, v in history[-1].items() if k.startswith("held_out_")}
    else:
        errors = held_out_errors() if held_out_errors is not None else {}
    return model, {"history": history, "held_out_errors": errors}


@torch.no_grad()
def vision_errors(model, batch: dict, chunk: int = 128) -> dict:
    """Held-out errors of a vision estimator over the images of ``batch`` (see :func:`prediction_errors`)."""
    from velcro_rl.baselines.estimators.vision_data import images

    model.eval()
    parts = [model(images(batch, slice(i, i + chunk))) for i in range(0, int(batch["rgb"].shape[0]), chunk)]
    prediction = tuple(torch.cat([p[j] for p in parts]) for j in range(3))
    return prediction_errors(prediction, batch["point_cm"], batch["normal"], batch["direction"],
                             torch.ones(len(batch["point_cm"]), dtype=torch.bool))


def run(cfg: EstimatorAppConfig | DictConfig, run_dir: str | Path) -> dict:
    """Collect (or load) the data, fit, save; returns the summary (also written as summary.json)."""
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EstimatorAppConfig), cfg))
    torch.set_num_threads(max(1, int(cfg.fit.threads)))
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    dataset, dataset_path = _dataset(cfg, run_dir)
    collect_s = time.monotonic() - t0
    t1 = time.monotonic()
    if cfg.kind == "tactile":
        train, held_out = data_lib.split(dataset, cfg.fit.held_out, seed=cfg.fit.seed)
        model, info = fit_estimator(train, held_out, cfg.fit, progress=cfg.progress)
        sizes = {"moves": int(dataset["mask"].sum()), "train_episodes": int(train["features"].shape[0]),
                 "held_out_episodes": int(held_out["features"].shape[0])}
    else:
        from velcro_rl.baselines.estimators import vision_data

        train, held_out = vision_data.split_images(dataset, cfg.fit.held_out, seed=cfg.fit.seed)
        model, info = fit_vision_estimator(train, held_out, cfg.fit, int(dataset["config"]["image_size"]),
                                           progress=cfg.progress)
        sizes = {"images": int(dataset["rgb"].shape[0]), "train_images": int(train["rgb"].shape[0]),
                 "held_out_images": int(held_out["rgb"].shape[0]),
                 "held_out_episodes": int(held_out["episode"].unique().numel()),
                 "image_size": int(dataset["config"]["image_size"])}
    fit_s = time.monotonic() - t1
    outcomes = dataset["outcomes"]
    summary = {
        "kind": cfg.kind,
        "dataset": str(dataset_path),
        "episodes": len(outcomes),
        **sizes,
        "outcomes": {o: outcomes.count(o) for o in sorted(set(outcomes))},
        "held_out_errors": info["held_out_errors"],
        "collect_seconds": round(collect_s, 1),
        "fit_seconds": round(fit_s, 1),
        "config": OmegaConf.to_container(OmegaConf.structured(cfg)),
        "history": info["history"],
    }
    meta = {k: summary[k] for k in ("kind", "episodes", *sizes, "held_out_errors", "config")}
    meta["command"] = "python -m velcro_rl.baselines.train_estimator " + " ".join(
        f"{k}={v}" for k, v in _flat(summary["config"]).items())
    summary["estimator"] = str(model.save(run_dir / "estimator.pt", metadata=meta))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _dataset(cfg: EstimatorAppConfig, run_dir: Path) -> tuple[dict, Path]:
    """The run's dataset: ``data.load``, or collected now and saved as ``run_dir/dataset.pt``."""
    d = cfg.data
    if cfg.kind == "tactile":
        from velcro_rl.baselines.estimators.tactile_data import (
            collect_dataset as collect,
        )
        from velcro_rl.baselines.estimators.tactile_data import load_dataset as load
        from velcro_rl.baselines.estimators.tactile_data import save_dataset as save

        extra = {}
    else:
        from velcro_rl.baselines.estimators.vision_data import (
            collect_image_dataset as collect,
        )
        from velcro_rl.baselines.estimators.vision_data import (
            load_image_dataset as load,
        )
        from velcro_rl.baselines.estimators.vision_data import (
            save_image_dataset as save,
        )

        extra = {"image_size": int(d.image_size), "image_rate": float(d.image_rate)}
    if d.load:
        return load(d.load), Path(d.load)
    dataset = collect(d.episodes, env=d.env, seed=d.seed, max_random=d.max_random, workers=d.workers,
                      progress=cfg.progress,
                      task_kwargs={} if d.max_actions is None else {"max_actions": int(d.max_actions)}, **extra)
    return dataset, save(dataset, run_dir / "dataset.pt")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="estimator")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from velcro_rl.utils.run_control import use_standard_start_method

    use_standard_start_method()
    summary = run(cfg, HydraConfig.get().runtime.output_dir)
    e = summary["held_out_errors"]
    sizes = {k: summary[k] for k in ("moves", "images") if k in summary}
    print(json.dumps({"estimator": summary["estimator"], "episodes": summary["episodes"], **sizes,
                      **{k: round(v, 3) for k, v in e.items() if isinstance(v, float)}}))


def main() -> None:
    """Console-script entry point."""
    _hydra_main()


if __name__ == "__main__":
    main()
