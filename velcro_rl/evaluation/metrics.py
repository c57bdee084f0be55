"""Episode records and the paper's evaluation metrics.

The paper (REFERENCE.md section 4) reports, per test case:

- ``eta``: success rate (all hooks broken);
- ``t_f``: mean finish time in primitive actions. Following our brief it is averaged over the
  successful episodes only; ``t_f_capped`` additionally gives the variant that counts every
  failure as the time limit, which is how the paper's open-loop figures read;
- ``G``: mean episodic return (hooks broken, at most 216);
- the distribution of the final peeled fraction in five bins (0-20, 20-40, 40-60, 60-80,
  80-100 %), each bin's share of the episodes.

Everything here is plain Python/numpy on :class:`EpisodeResult` records, so it can be unit tested
on handmade episodes and reused on results produced anywhere (TorchRL rollouts, scripted
baselines, the real robot).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

PEELED_BIN_EDGES: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
"""Edges of the 5 peeled-fraction bins; the last bin is closed (1.0 falls in 80-100 %)."""
PEELED_BIN_LABELS: tuple[str, ...] = ("0-20", "20-40", "40-60", "60-80", "80-100")


@dataclasses.dataclass
class EpisodeResult:
    """Outcome of one evaluation episode.

    Attributes:
        index: position of the episode in its evaluation set.
        geometry: the geometry the episode ran on, as a plain dict (``None`` if unknown).
        success: all hooks broken.
        lost_hold: the episode ended because the gripper lost the handle.
        finish_time: primitive actions executed (a macro-step of ``k`` primitives counts ``k``).
        episode_return: sum of rewards (hooks broken).
        peeled: peeled fraction in ``[0, 1]`` at the end of the episode.
        decisions: agent decisions (macro-steps); equals ``finish_time`` for ``tau = 1``.
        diverged: the simulation diverged (counted as a failure).
        action_counts: decisions per action index (``spec.ACTION_DIRECTIONS`` order), if known.
    """

    index: int
    geometry: dict[str, Any] | None
    success: bool
    lost_hold: bool
    finish_time: int
    episode_return: float
    peeled: float
    decisions: int = 0
    diverged: bool = False
    action_counts: list[int] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeResult:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def peeled_histogram(peeled: Sequence[float] | np.ndarray) -> list[float]:
    """Share of episodes in each of the 5 peeled-fraction bins (sums to 1; zeros if empty)."""
    values = np.clip(np.asarray(peeled, dtype=np.float64).reshape(-1), 0.0, 1.0)
    if values.size == 0:
        return [0.0] * (len(PEELED_BIN_EDGES) - 1)
    # Inner edges only: p < 0.2 -> bin 0, ..., p >= 0.8 -> bin 4 (so 1.0 lands in the last bin).
    idx = np.digitize(values, PEELED_BIN_EDGES[1:-1], right=False)
    counts = np.bincount(idx, minlength=len(PEELED_BIN_EDGES) - 1)
    return (counts / values.size).tolist()


def _mean(values: Iterable[float]) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def summarize(results: Sequence[EpisodeResult], time_limit: int = 200) -> dict[str, Any]:
    """The paper's summary of a set of episodes.

    Args:
        results: episode records.
        time_limit: the episode limit in primitive actions, used by ``t_f_capped``.

    Returns:
        A JSON-ready dict: ``episodes``, ``eta`` (success rate), ``t_f`` (mean finish time over
        successes, ``None`` without successes), ``t_f_capped`` (failures counted as
        ``time_limit``), ``G`` and ``G_std`` (episodic return), ``lost_hold_rate``,
        ``diverged_rate``, ``peeled_mean``, ``peeled_hist`` (label -> share of episodes) and
        ``action_share`` (share of decisions per action index, ``None`` if not recorded).
    """
    n = len(results)
    successes = [r for r in results if r.success]
    hist = peeled_histogram([r.peeled for r in results])
    returns = [float(r.episode_return) for r in results]
    return {
        "episodes": n,
        "eta": len(successes) / n if n else None,
        "t_f": _mean(float(r.finish_time) for r in successes),
        "t_f_capped": _mean(float(r.finish_time) if r.success else float(time_limit) for r in results),
        "G": _mean(returns),
        "G_std": float(np.std(returns)) if returns else None,
        "lost_hold_rate": (sum(bool(r.lost_hold) for r in results) / n) if n else None,
        "diverged_rate": (sum(bool(r.diverged) for r in results) / n) if n else None,
        "peeled_mean": _mean(float(r.peeled) for r in results),
        "peeled_hist": dict(zip(PEELED_BIN_LABELS, hist)),
        "action_share": _action_share(results),
    }


def _action_share(results: Sequence[EpisodeResult]) -> list[float] | None:
    """Share of all decisions given to each action (``None`` when no episode recorded them)."""
    counts = [r.action_counts for r in results if r.action_counts]
    if not counts:
        return None
    total = np.sum(np.asarray(counts, dtype=np.float64), axis=0)
    return (total / max(1.0, total.sum())).tolist()


def flat_metrics(summary: Mapping[str, Any], prefix: str = "eval/") -> dict[str, float]:
    """Scalar view of a :func:`summarize` output for loggers (``None`` entries dropped)."""
    out: dict[str, float] = {}
    for key, value in summary.items():
        if key == "peeled_hist":
            for label, share in value.items():
                out[f"{prefix}peeled_{label.replace('-', '_')}"] = float(share)
        elif key == "action_share":
            for i, share in enumerate(value or []):
                out[f"{prefix}action_share_{i}"] = float(share)
        elif value is not None and not (isinstance(value, float) and math.isnan(value)):
            out[f"{prefix}{key}"] = float(value)
    return out
