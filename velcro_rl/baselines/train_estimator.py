"""Estimator application: collect labelled exploration episodes, fit the boundary estimator, save it.

    python -m velcro_rl.baselines.train_estimator kind=tactile                  # the paper: 1000 episodes
    python -m velcro_rl.baselines.train_estimator kind=tactile data.episodes=50 fit.epochs=5   # a quick look
    python -m velcro_rl.baselines.train_estimator kind=tactile data.load=<dataset.pt>        # reuse data

Writes into the run directory (``outputs/estimator/<date>/<time>`` by default): ``dataset.pt`` (format
in :mod:`velcro_rl.baselines.estimator_data`), ``estimator.pt`` (weights, normaliser, and how it was
made), and ``summary.json`` with the held-out errors (boundary position in cm, normal and direction
in degrees). ``evaluate agent=tactile_greedy checkpoint=<run dir>/estimator.pt`` then runs the
baseline on it.

``kind=vision`` (the paper's vision-greedy, a ResNet-18 on RGB-D) is not implemented: it needs
torchvision, which is not among this project's dependencies yet; the app says so and stops.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from velcro_rl.baselines import estimator_data as data_lib
from velcro_rl.baselines.estimator import BoundaryEstimator, boundary_errors, boundary_loss

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")
KINDS = ("tactile", "vision")


@dataclass
class DataConfig:
    """Exploration data: ``episodes`` on ``env`` (seeds ``seed + i``), ``max_random`` the largest
    per-episode share of random moves, ``workers`` collector processes, ``max_actions`` the episode
    length (None: the task's 200); ``load`` reuses a saved dataset instead."""

    episodes: int = 1000
    env: str = "train"
    seed: int = 10_000
    max_random: float = 0.5
    workers: int = 2
    max_actions: Optional[int] = None
    load: Optional[str] = None


@dataclass
class FitConfig:
    """Supervised fit: Adam, whole episodes as sequences, ``held_out`` share of the episodes kept
    for the errors."""

    epochs: int = 40
    batch_size: int = 32
    lr: float = 1e-3
    hidden: int = 128
    held_out: float = 0.1
    seed: int = 0
    max_grad_norm: float = 5.0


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


def fit_estimator(train: dict, held_out: dict | None, cfg: FitConfig, progress: bool = False,
                  log=print) -> tuple[BoundaryEstimator, dict]:
    """Fit a :class:`BoundaryEstimator` on ``train`` (split layout of
    :func:`~velcro_rl.baselines.estimator_data.split`); returns it and the loss history with the
    held-out errors."""
    torch.manual_seed(cfg.seed)
    mask = train["mask"]
    valid = train["features"][mask]
    mean, std = valid.mean(0), valid.std(0).clamp_min(1e-3)
    model = BoundaryEstimator(hidden=cfg.hidden, mean=mean, std=std)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    n = int(train["features"].shape[0])
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    epochs = range(int(cfg.epochs))
    if progress:
        from tqdm.auto import tqdm

        epochs = tqdm(epochs, desc="fitting", unit="epoch", dynamic_ncols=True)
    for epoch in epochs:
        model.train()
        order = torch.randperm(n, generator=gen)
        total, batches = 0.0, 0
        for i in range(0, n, int(cfg.batch_size)):
            idx = order[i:i + int(cfg.batch_size)]
            t = int(train["lengths"][idx].max())
            pred, _ = model(train["features"][idx, :t])
            loss = boundary_loss(pred, train["offset_cm"][idx, :t], train["normal"][idx, :t],
                                 train["direction"][idx, :t], train["mask"][idx, :t])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            opt.step()
            total, batches = total + loss.item(), batches + 1
        row = {"epoch": epoch + 1, "train_loss": total / max(1, batches)}
        if held_out is not None and held_out["features"].shape[0] > 0:
            model.eval()
            row.update({f"held_out_{k}": v for k, v in boundary_errors(model, held_out).items()})
        history.append(row)
        if progress and hasattr(epochs, "set_postfix"):
            epochs.set_postfix(loss=f"{row['train_loss']:.3g}",
                               pos_cm=f"{row.get('held_out_position_cm_median', float('nan')):.2f}")
    model.eval()
    return model, {"history": history}


def run(cfg: EstimatorAppConfig | DictConfig, run_dir: str | Path) -> dict:
    """Collect (or load) the data, fit, save; returns the summary (also written as summary.json)."""
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EstimatorAppConfig), cfg))
    torch.set_num_threads(1)
    if cfg.kind == "vision":
        raise NotImplementedError(
            "kind=vision (vision-greedy: ResNet-18 on RGB-D) is not implemented yet: it needs torchvision, which "
            "is not a dependency of this project; kind=tactile works")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    if cfg.data.load:
        dataset = data_lib.load_dataset(cfg.data.load)
        dataset_path = Path(cfg.data.load)
    else:
        dataset = data_lib.collect_dataset(cfg.data.episodes, env=cfg.data.env, seed=cfg.data.seed,
                                           max_random=cfg.data.max_random, workers=cfg.data.workers,
                                           progress=cfg.progress,
                                           task_kwargs=({} if cfg.data.max_actions is None
                                                        else {"max_actions": int(cfg.data.max_actions)}))
        dataset_path = data_lib.save_dataset(dataset, run_dir / "dataset.pt")
    collect_s = time.monotonic() - t0
    train, held_out = data_lib.split(dataset, cfg.fit.held_out, seed=cfg.fit.seed)
    t1 = time.monotonic()
    model, info = fit_estimator(train, held_out, cfg.fit, progress=cfg.progress)
    fit_s = time.monotonic() - t1
    errors = boundary_errors(model, held_out) if held_out["features"].shape[0] else {}
    outcomes = dataset["outcomes"]
    summary = {
        "kind": cfg.kind,
        "dataset": str(dataset_path),
        "episodes": len(outcomes),
        "moves": int(dataset["mask"].sum()),
        "train_episodes": int(train["features"].shape[0]),
        "held_out_episodes": int(held_out["features"].shape[0]),
        "outcomes": {o: outcomes.count(o) for o in sorted(set(outcomes))},
        "held_out_errors": errors,
        "collect_seconds": round(collect_s, 1),
        "fit_seconds": round(fit_s, 1),
        "config": OmegaConf.to_container(OmegaConf.structured(cfg)),
        "history": info["history"],
    }
    meta = {k: summary[k] for k in ("kind", "episodes", "moves", "held_out_errors", "config")}
    meta["command"] = "python -m velcro_rl.baselines.train_estimator " + " ".join(
        f"{k}={v}" for k, v in _flat(summary["config"]).items())
    summary["estimator"] = str(model.save(run_dir / "estimator.pt", metadata=meta))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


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

    from velcro_rl.run_control import use_standard_start_method

    use_standard_start_method()
    summary = run(cfg, HydraConfig.get().runtime.output_dir)
    e = summary["held_out_errors"]
    print(json.dumps({"estimator": summary["estimator"], "episodes": summary["episodes"], "moves": summary["moves"],
                      **{k: round(v, 3) for k, v in e.items() if isinstance(v, float)}}))


def main() -> None:
    """Console-script entry point."""
    _hydra_main()


if __name__ == "__main__":
    main()
