"""What a report reads: evaluation JSON files and training run folders, found and aggregated.

Several evaluations of one method, tau and case (seeds) are averaged; :func:`latest_per_run` keeps each
run's newest evaluation."""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from velcro_rl.evaluation.metrics import PEELED_BIN_LABELS
from velcro_rl.reporting import paper

CASES = (1, 2, 3)


def _is_evaluation(data) -> bool:
    # a report on explicit geometries (case null) is no test-case evaluation: it has no Table I cell
    return (isinstance(data, dict) and {"summary", "case", "agent"} <= set(data) and data["case"] is not None
            and "eta" in data["summary"])


def json_files(paths: Iterable[str | Path]) -> list[tuple[Path, Any]]:
    """``(file, parsed JSON)`` of every ``.json`` file given or under the folders given, each once;
    unreadable files are skipped, a missing path raises ``FileNotFoundError``."""
    found, seen = [], set()
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise FileNotFoundError(f"no such file or folder: {path}")
        for f in [path] if path.is_file() else sorted(path.rglob("*.json")):
            if f.resolve() in seen or f.suffix != ".json":
                continue
            seen.add(f.resolve())
            try:
                found.append((f, json.loads(f.read_text())))
            except (OSError, ValueError):
                continue
    return found


def find_inputs(paths: Iterable[str | Path]) -> tuple[list[dict], list[Path]]:
    """Evaluation reports (dicts, each with its ``path``) and training run directories under ``paths``."""
    evaluations = [{**data, "path": str(f)} for f, data in json_files(paths) if _is_evaluation(data)]
    runs, seen = [], set()
    for raw in paths:
        path = Path(raw)
        dirs = [path, *sorted(p.parent for p in path.rglob("config.yaml"))] if path.is_dir() else []
        for d in dirs:
            if (d / "config.yaml").is_file() and (d / "logs").is_dir() and d.resolve() not in seen:
                seen.add(d.resolve())
                runs.append(d)
    return evaluations, runs


def evaluation_key(report: dict) -> tuple[str, int | None]:
    """``(method key, tau)`` of an evaluation report (tau None for scripted baselines)."""
    if "obs" in report and report.get("obs") is not None:
        return paper.method_key(report["agent"], report["obs"]), int(report.get("tau", 1))
    return report["agent"], None


def latest_per_run(evaluations: Sequence[dict]) -> list[dict]:
    """One report per (training run, case, episodes, seed): the one of the run's latest checkpoint.

    A training run's checkpoints (e.g. at 45 and 95 minutes) are not independent runs; copies of a
    report in several folders are one report. Baselines are keyed by agent and seed. Two reports with
    one key and one checkpoint age whose figures differ (e.g. a baseline evaluated with two
    estimators) raise a ValueError naming both files: no silent pick between them.
    """
    best: dict[tuple, dict] = {}
    for r in evaluations:
        checkpoint = r.get("checkpoint")
        run = str(Path(checkpoint).parent.parent) if checkpoint else r["agent"]
        key = (run, int(r["case"]), r.get("episodes_requested"), r.get("seed"))
        frames = _frames(r)
        if key in best and frames == _frames(best[key]) and r["summary"] != best[key]["summary"]:
            raise ValueError(
                f"two evaluation reports of {r['agent']} on case {r['case']} (seed {r.get('seed')}, "
                f"{r.get('episodes_requested')} episodes) disagree: {best[key].get('path')} and {r.get('path')}; "
                f"give the report only the one it should show (a file, or a folder without the other)")
        if key not in best or frames > _frames(best[key]):
            best[key] = r
    return list(best.values())


def _frames(report: dict) -> int:
    return (report.get("counters") or {}).get("frames", 0) or 0


def aggregate(evaluations: Sequence[dict]) -> dict[tuple[str, int | None, int], dict]:
    """``(method, tau, case) -> {eta, t_f, G, peeled_hist, runs, episodes}`` averaged over training runs
    (:func:`latest_per_run` first)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in latest_per_run(evaluations):
        method, tau = evaluation_key(r)
        groups[(method, tau, int(r["case"]))].append(r["summary"])
    out = {}
    for key, summaries in groups.items():
        def mean(name):
            values = [s[name] for s in summaries if s.get(name) is not None and not _nan(s[name])]
            return float(np.mean(values)) if values else None

        hist = np.mean([[s["peeled_hist"][b] for b in PEELED_BIN_LABELS] for s in summaries], axis=0)
        out[key] = {"eta": mean("eta"), "t_f": mean("t_f"), "G": mean("G"), "peeled_hist": hist.tolist(),
                    "runs": len(summaries), "episodes": int(sum(s.get("episodes", 0) for s in summaries))}
    return out


def _nan(x) -> bool:
    return isinstance(x, float) and math.isnan(x)


def find_test_curves(paths: Iterable[str | Path]) -> list[dict]:
    """Checkpoint curves (``studies/learning/checkpoint_curve.py``: test success of a run's
    checkpoints against its training minutes) under ``paths``, each with its ``path`` and ``arm`` (the
    run's label without its ``_s<seed>`` suffix: the runs of one recipe)."""
    curves = []
    for f, data in json_files(paths):
        if isinstance(data, dict) and data.get("study") == "checkpoint_curve" and data.get("curve"):
            label = str(data.get("label") or Path(data["run"]).name)
            curves.append({**data, "path": str(f), "arm": re.sub(r"_s\d+$", "", label)})
    return curves
