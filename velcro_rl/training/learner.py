"""The learner: gradient steps of the sequence double-DQN loss on replayed slices (and demonstrations).

:class:`Learner` owns what an update touches: the loss module (online and target Q-networks), its
target updater, the optimiser, and where the batches come from (the replay buffer and, with
``demo.*``, a demonstration store). :meth:`Learner.update` makes ``n`` steps and returns their mean
metrics (``train/loss``, ``train/td_error``, ``train/q_value``, ``train/grad_norm`` and the
auxiliaries'). A step whose loss, gradient norm or Q-values are not finite changes nothing (weights,
optimiser state and target stay as they were) and is counted; after ``skip_nonfinite`` in a row
:attr:`Learner.stop_reason` says why the run cannot go on.
"""

from __future__ import annotations

import logging
from collections.abc import MutableMapping

import torch
from torchrl.modules import set_recurrent_mode

log = logging.getLogger("velcro_rl.train")


def make_optimizer(params, cfg) -> torch.optim.Optimizer:
    """RMSProp (default), Adam or SGD from an :class:`~velcro_rl.training.config.OptimConfig`."""
    params = list(params)
    if cfg.name == "rmsprop":
        return torch.optim.RMSprop(params, lr=cfg.lr, alpha=cfg.alpha, eps=cfg.eps, momentum=cfg.momentum,
                                   weight_decay=cfg.weight_decay)
    if cfg.name == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, eps=cfg.eps, weight_decay=cfg.weight_decay)
    if cfg.name == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    raise ValueError(f"optim.name must be rmsprop, adam or sgd, got {cfg.name!r}")


def grad_norm(params, max_norm: float | None) -> torch.Tensor:
    """Total gradient norm, clipped to ``max_norm`` when set (``None``: measured only)."""
    return torch.nn.utils.clip_grad_norm_(params, float("inf") if max_norm is None else float(max_norm))


class Learner:
    """Optimiser steps of ``loss_module`` on batches of ``replay`` (and of ``demos``).

    Args:
        loss_module: the sequence DQN loss (:func:`velcro_rl.objectives.make_loss`).
        target_updater: its target-network updater (stepped after every applied update).
        optimizer: over ``loss_module``'s parameters.
        replay: the sequence replay buffer (``sample()`` gives ``[B, T]`` slices).
        counters: the run's counters; ``updates`` and ``skipped_updates`` are incremented here.
        max_grad_norm: gradient clip (``None``: measured, not clipped).
        skip_nonfinite: non-finite updates in a row after which :attr:`stop_reason` is set (0: never).
        demos: a demonstration store (``sample(rows)``) or ``None``.
        demo_rows: whole demonstrations added to each update's loss.
        device: where batches go before the loss.
    """

    def __init__(self, loss_module, target_updater, optimizer, replay, counters: MutableMapping,
                 max_grad_norm: float | None = 10.0, skip_nonfinite: int = 100, demos=None, demo_rows: int = 0,
                 device: torch.device | str = "cpu"):
        self.loss_module = loss_module
        self.target_updater = target_updater
        self.optimizer = optimizer
        self.replay = replay
        self.counters = counters
        self.max_grad_norm = max_grad_norm
        self.skip_nonfinite = int(skip_nonfinite)
        self.demos = demos
        self.demo_rows = int(demo_rows)
        self.device = torch.device(device)
        self.nonfinite_in_row = 0
        self.stop_reason: str | None = None
        """Set when ``skip_nonfinite`` updates in a row were non-finite: the run must stop."""

    def update(self, updates: int, demonstrations_only: bool = False) -> dict[str, float]:
        """``updates`` optimiser steps on replay slices (plus ``demo_rows`` demonstrations each when the
        run has them); with ``demonstrations_only`` on demonstrations alone (DQfD's pre-training).
        Returns the steps' mean metrics under ``train/``."""
        stats: dict[str, list[float]] = {"loss": [], "td_error": [], "q_value": [], "grad_norm": []}
        for _ in range(int(updates)):
            sample = None if demonstrations_only else self.replay.sample().to(self.device)
            with set_recurrent_mode(True):
                out = self.loss_module(sample) if sample is not None else None
                demo = None
                if self.demos is not None:
                    demo = self.loss_module(self.demos.sample(self.demo_rows).to(self.device))
            if out is None:  # pre-training: the demonstrations' loss is the loss
                out, demo = demo, None
            loss = out["loss"] if demo is None else out["loss"] + demo["loss"]
            self.optimizer.zero_grad(set_to_none=True)
            finite = bool(torch.isfinite(loss)) and bool(torch.isfinite(out["q_value"]).all())
            if finite:
                loss.backward()
                gn = grad_norm(self.loss_module.parameters(), self.max_grad_norm)
                finite = bool(torch.isfinite(gn))
            if not finite:
                self._skip()
                if self.skip_nonfinite and self.nonfinite_in_row >= self.skip_nonfinite:
                    break
                continue
            self.nonfinite_in_row = 0
            self.optimizer.step()
            self.target_updater.step()
            if sample is not None:
                self.replay.update_priority(sample)  # a no-op for a uniform buffer
            self.counters["updates"] += 1
            _record(stats, loss, gn, out, demo)
        metrics = {f"train/{k}": sum(v) / len(v) for k, v in stats.items() if v}
        metrics["train/skipped_updates"] = float(self.counters["skipped_updates"])
        if self.skip_nonfinite and self.nonfinite_in_row >= self.skip_nonfinite:
            self.stop_reason = (f"{self.nonfinite_in_row} updates in a row had a non-finite loss, gradient or "
                                "Q-value (the weights are intact: see docs on lowering optim.lr)")
        return metrics

    def _skip(self) -> None:
        """A non-finite step: nothing reaches the weights or the optimiser's state; the target is not stepped."""
        self.optimizer.zero_grad(set_to_none=True)
        self.counters["skipped_updates"] += 1
        self.nonfinite_in_row += 1
        if self.nonfinite_in_row == 1 or self.nonfinite_in_row % 100 == 0:
            log.warning("non-finite loss, gradient or Q-value: update skipped (%d in a row, %d in all)",
                        self.nonfinite_in_row, self.counters["skipped_updates"])


def _record(stats: dict[str, list[float]], loss, gn, out, demo) -> None:
    """Append one applied step's figures to ``stats`` (the auxiliaries' and demonstrations' too)."""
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
