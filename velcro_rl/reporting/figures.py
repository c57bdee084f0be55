"""The report's figures: Fig. 5 (peeled fraction per method and case) and the training curves."""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from velcro_rl.evaluation.metrics import PEELED_BIN_LABELS
from velcro_rl.reporting import paper
from velcro_rl.reporting.inputs import CASES
from velcro_rl.reporting.tables import table1_rows
from velcro_rl.training.logger import read_csv_scalars


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int) -> Path:
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)
    return path


def fig5(agg: dict, path: Path) -> Path:
    """100 % stacked bars of the peeled fraction per method, one panel per test case (a PNG)."""
    return _save(fig5_figure(agg), path, dpi=120)


def fig5_figure(agg: dict):
    """The matplotlib Figure of :func:`fig5` (open: the caller closes it)."""
    plt = _pyplot()
    rows = table1_rows(agg)
    fig, axes = plt.subplots(1, len(CASES), figsize=(4.2 * len(CASES), 0.35 * len(rows) + 1.6), sharey=True)
    colours = plt.get_cmap("viridis")(np.linspace(0.1, 0.9, len(PEELED_BIN_LABELS)))
    for ax, case in zip(np.atleast_1d(axes), CASES):
        labels = [label for label, _cells, _ref in rows]
        left = np.zeros(len(rows))
        for b, name in enumerate(PEELED_BIN_LABELS):
            widths = np.array([100 * (cells[case]["peeled_hist"][b] if cells[case] else 0.0) for _l, cells, _r in rows])
            ax.barh(labels, widths, left=left, color=colours[b], label=f"{name} %")
            left += widths
        ax.set_xlim(0, 100)
        ax.set_title(f"Test case {case}")
        ax.set_xlabel("episodes (%)")
        ax.invert_yaxis()
    np.atleast_1d(axes)[-1].legend(title="peeled", fontsize=7, title_fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def read_run_curves(run_dir: Path) -> dict | None:
    """Training curves of one run from its CSV logs: per training step (decisions), episodes, minutes,
    success and return; None without CSV logs."""
    scalars = read_csv_scalars(run_dir / "logs")
    need = ("train/episode_success", "train/episode_return", "train/episodes", "time/train_minutes")
    if not all(k in scalars for k in need):
        return None

    def lookup(name):
        return dict(scalars[name])

    episodes, minutes = lookup("train/episodes"), lookup("time/train_minutes")
    steps = [s for s, _ in scalars["train/episode_success"] if s in episodes and s in minutes]
    success = lookup("train/episode_success")
    ret = lookup("train/episode_return")
    name = run_dir.name
    cfg_text = (run_dir / "config.yaml").read_text()
    exp = re.search(r"^exp_name:\s*(\S+)", cfg_text, re.M)
    exp_name = exp.group(1) if exp and exp.group(1) not in ("null", "None", "~") else None
    return {"run": str(run_dir), "name": name, "group": _group_name(run_dir, exp_name),
            "episodes": np.array([episodes[s] for s in steps]), "minutes": np.array([minutes[s] for s in steps]),
            "success": np.array([success[s] for s in steps]), "return": np.array([ret.get(s, np.nan) for s in steps])}


def _group_name(run_dir: Path, exp_name: str | None) -> str:
    """A run's configuration without its seed (runs differing only by seed are one curve)."""
    if exp_name is None:
        logs = sorted(p.name for p in (run_dir / "logs").iterdir() if p.is_dir())
        exp_name = logs[0] if logs else run_dir.name
    return re.sub(r"-s\d+$", "", exp_name)


def _smooth(x: np.ndarray, y: np.ndarray, grid: np.ndarray, window: float) -> np.ndarray:
    """Mean of ``y`` over ``x`` within +-window/2 of each grid point (NaN where empty)."""
    out = np.full(grid.shape, np.nan)
    for i, g in enumerate(grid):
        m = (x >= g - window / 2) & (x <= g + window / 2) & np.isfinite(y)
        if m.any():
            out[i] = y[m].mean()
    return out


def training_curves(curves: Sequence[dict], path: Path) -> Path:
    """Success and return against episodes and wall time; mean line and range over runs per group (a PNG)."""
    return _save(training_curves_figure(curves), path, dpi=110)


def training_curves_figure(curves: Sequence[dict]):
    """The matplotlib Figure of :func:`training_curves` (open: the caller closes it)."""
    plt = _pyplot()
    groups: dict[str, list[dict]] = defaultdict(list)
    for c in curves:
        groups[c["group"]].append(c)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    panels = [("episodes", "success", axes[0, 0]), ("minutes", "success", axes[0, 1]),
              ("episodes", "return", axes[1, 0]), ("minutes", "return", axes[1, 1])]
    for x_key, y_key, ax in panels:
        for group, runs in sorted(groups.items()):
            top = min(float(r[x_key].max()) for r in runs if r[x_key].size)
            grid = np.linspace(0.0, top, 60)
            ys = np.array([_smooth(r[x_key], r[y_key], grid, window=max(top / 20, 1e-9)) for r in runs])
            mean = np.nanmean(ys, axis=0)
            (line,) = ax.plot(grid, mean, label=f"{group} ({len(runs)} run{'s' if len(runs) > 1 else ''})")
            if len(runs) > 1:
                ax.fill_between(grid, np.nanmin(ys, 0), np.nanmax(ys, 0), color=line.get_color(), alpha=0.2)
        ax.set_xlabel("training episodes" if x_key == "episodes" else "training wall time (min)")
        ax.set_ylabel("training success rate" if y_key == "success" else "training return (hooks)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def checkpoint_success_figure(curves: Sequence[dict], path: Path) -> Path:
    """Greedy test success against training minutes, one panel per test case: each run thin, each
    arm's mean over its runs (at the runs' checkpoints, matched by order) thick (a PNG)."""
    return _save(checkpoint_success_plot(curves), path, dpi=110)


def checkpoint_success_plot(curves: Sequence[dict]):
    """The matplotlib Figure of :func:`checkpoint_success_figure` (open: the caller closes it)."""
    plt = _pyplot()
    cases = sorted({c for curve in curves for c in curve["cases"]})
    arms: dict[str, list[dict]] = defaultdict(list)
    for curve in curves:
        arms[curve["arm"]].append(curve)
    fig, axes = plt.subplots(1, len(cases), figsize=(5.2 * len(cases), 3.8), sharey=True, squeeze=False)
    for ax, case in zip(axes[0], cases):
        key = f"eta_case{case}"
        for arm, runs in sorted(arms.items()):
            color = None
            for run in runs:
                xs = [p["minutes"] for p in run["curve"] if key in p]
                ys = [100 * p[key] for p in run["curve"] if key in p]
                (line,) = ax.plot(xs, ys, lw=0.8, alpha=0.5, marker=".", color=color)
                color = line.get_color()
            n = min(len(r["curve"]) for r in runs)
            mean_x = [np.mean([r["curve"][i]["minutes"] for r in runs]) for i in range(n)]
            mean_y = [100 * np.mean([r["curve"][i].get(key, np.nan) for r in runs]) for i in range(n)]
            ax.plot(mean_x, mean_y, lw=2.2, color=color, label=f"{arm} ({len(runs)} run{'s' if len(runs) > 1 else ''})")
        target = paper.TABLE1["multistep/full"].get(int(case))
        if target is not None:
            ax.axhline(100 * target[0], color="0.4", ls="--", lw=1, label="the paper's multi-step DRQN")
        ax.set_title(f"test case {case}, first {runs[0]['episodes']} geometries")
        ax.set_xlabel("training wall time (min)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("greedy success (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return fig
