"""Report application: evaluation results and training runs -> the paper's tables and figures.

    python -m velcro_rl.report RESULTS... [--out report/] [--readme README.md]

``RESULTS`` are evaluation JSON files written by ``python -m velcro_rl.evaluate``, training run
directories (with ``config.yaml`` and CSV logs), or folders holding either (searched recursively).
Writes into ``--out``:

* ``table1.md`` / ``table1.tex``: method x test case (success ``eta``, finish time ``t_f``, return ``G``),
  the paper's numbers beside ours; learned methods at tau = 8;
* ``table2.md`` / ``table2.tex``: the multi-step DRQN's success per tau (tau 1 = the single-step agent);
* ``fig5.png``: 100 % stacked bars of the peeled fraction (5 bins) per method and case;
* ``training_curves.png``: training success and return against episodes and wall time, mean and range
  over runs of the same configuration (seeds);
* ``index.md`` linking everything, and ``report.json`` with the numbers.

With ``--readme FILE`` the block of ``FILE`` between the ``velcro-report:begin`` / ``velcro-report:end``
comment lines is replaced by Table I and the figures: the project's README is generated this way.

Several evaluations of one method and case (e.g. seeds) are averaged; the cell says how many.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from velcro_rl import paper
from velcro_rl.metrics import PEELED_BIN_LABELS

CASES = (1, 2, 3)


# ------------------------------------------------------------------------------------------ inputs
def _is_evaluation(data) -> bool:
    return isinstance(data, dict) and {"summary", "case", "agent"} <= set(data) and "eta" in data["summary"]


def find_inputs(paths: Iterable[str | Path]) -> tuple[list[dict], list[Path]]:
    """Evaluation reports (dicts, each with its ``path``) and training run directories under ``paths``."""
    evaluations, runs, seen = [], [], set()
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise FileNotFoundError(f"no such file or folder: {path}")
        files = [path] if path.is_file() else sorted(path.rglob("*.json"))
        for f in files:
            if f.resolve() in seen or f.suffix != ".json":
                continue
            seen.add(f.resolve())
            try:
                data = json.loads(f.read_text())
            except (OSError, ValueError):
                continue
            if _is_evaluation(data):
                data["path"] = str(f)
                evaluations.append(data)
        dirs = [path] if path.is_dir() else []
        if path.is_dir():
            dirs += sorted(p.parent for p in path.rglob("config.yaml"))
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


# ------------------------------------------------------------------------------------------ tables
def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _num(x, digits=1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table1_rows(agg: dict) -> list[tuple[str, dict[int, dict | None], dict[int, tuple] | None]]:
    """Rows of Table I in the paper's order (then any other method): label, ours per case, paper's."""
    methods = [m for m in paper.METHOD_NAMES]
    ours = {m for (m, tau, _case) in agg if tau in (None, 8) or m.startswith(("singlestep", "reactive"))}
    methods += sorted(ours - set(methods))
    rows = []
    for m in methods:
        cells = {}
        for case in CASES:
            hit = [v for (mm, tau, c), v in agg.items() if mm == m and c == case
                   and (tau in (None, 8) or m.startswith(("singlestep", "reactive")))]
            cells[case] = hit[0] if hit else None
        if any(cells.values()):
            rows.append((paper.method_name(m), cells, paper.TABLE1.get(m)))
    return rows


def table1_markdown(agg: dict) -> str:
    head = "| method | " + " | ".join(f"T{c} eta | T{c} t_f | T{c} G" for c in CASES) + " |"
    lines = [head, "|---|" + "---|---|---|" * len(CASES)]
    for label, cells, ref in table1_rows(agg):
        parts = []
        for c in CASES:
            v, p = cells[c], (ref or {}).get(c)
            if v is None:
                parts += ["-", "-", "-"]
                continue
            runs = f" [{v['runs']} runs]" if v["runs"] > 1 else ""
            parts += [f"{_pct(v['eta'])}{runs}" + (f" ({_pct(p[0])})" if p else ""),
                      _num(v["t_f"]) + (f" ({p[1]:g})" if p else ""),
                      _num(v["G"]) + (f" ({p[2]:g})" if p else "")]
        lines.append(f"| {label} | " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n\nOurs (the paper's in brackets); t_f over successful episodes.\n"


def table1_latex(agg: dict) -> str:
    cols = "l" + "rrr" * len(CASES)
    lines = [r"\begin{tabular}{" + cols + "}", r"\toprule",
             " & " + " & ".join(rf"\multicolumn{{3}}{{c}}{{Test case {c}}}" for c in CASES) + r" \\",
             "Method & " + " & ".join([r"$\eta$ & $t_f$ & $G$"] * len(CASES)) + r" \\", r"\midrule"]
    for label, cells, _ref in table1_rows(agg):
        parts = []
        for c in CASES:
            v = cells[c]
            parts += ["--"] * 3 if v is None else [_pct(v["eta"]).replace(" %", r"\%"), _num(v["t_f"]), _num(v["G"])]
        lines.append(label.replace("_", r"\_") + " & " + " & ".join(parts) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def table2_cells(agg: dict) -> dict[int, dict[int, float | None]]:
    """tau -> case -> success of the multi-step DRQN (tau 1: the single-step agent with full obs)."""
    cells: dict[int, dict[int, float | None]] = {}
    for tau in (1, 2, 4, 8):
        for case in CASES:
            hit = agg.get(("multistep/full", tau, case)) or (agg.get(("singlestep/full", 1, case)) if tau == 1 else None)
            cells.setdefault(tau, {})[case] = None if hit is None else hit["eta"]
    return cells


def table2_markdown(agg: dict) -> str:
    cells = table2_cells(agg)
    lines = ["| tau | " + " | ".join(f"T{c} eta" for c in CASES) + " |", "|---|" + "---|" * len(CASES)]
    for tau, row in cells.items():
        lines.append(f"| {tau} | " + " | ".join(f"{_pct(row[c])} ({_pct(paper.TABLE2[tau][c])})" for c in CASES) + " |")
    return "\n".join(lines) + "\n\nOurs (the paper's in brackets).\n"


def table2_latex(agg: dict) -> str:
    cells = table2_cells(agg)
    lines = [r"\begin{tabular}{l" + "r" * len(CASES) + "}", r"\toprule",
             r"$\tau$ & " + " & ".join(f"Test case {c}" for c in CASES) + r" \\", r"\midrule"]
    for tau, row in cells.items():
        lines.append(f"{tau} & " + " & ".join("--" if row[c] is None else _pct(row[c]).replace(" %", r"\%")
                                                for c in CASES) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------ figures
def fig5(agg: dict, path: Path) -> Path:
    """100 % stacked bars of the peeled fraction per method, one panel per test case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def read_run_curves(run_dir: Path) -> dict | None:
    """Training curves of one run from its CSV logs: per training step (decisions), episodes, minutes,
    success and return; None without CSV logs."""
    from velcro_rl.logging_utils import read_csv_scalars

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
    """Success and return against episodes and wall time; mean line and range over runs per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------ app
def build_report(paths: Sequence[str | Path], out: str | Path) -> dict:
    """Write the report for ``paths`` into ``out``; returns what was written and the numbers."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    evaluations, runs = find_inputs(paths)
    if not evaluations and not runs:
        raise ValueError(f"no evaluation JSON or training run found in {', '.join(map(str, paths))}")
    agg = aggregate(evaluations)
    written = {}
    sections = ["# velcro-rl report", "",
                f"{len(evaluations)} evaluation file(s), {len(runs)} training run(s).", ""]
    if evaluations:
        for name, text in (("table1.md", table1_markdown(agg)), ("table1.tex", table1_latex(agg)),
                           ("table2.md", table2_markdown(agg)), ("table2.tex", table2_latex(agg))):
            (out / name).write_text(text)
            written[name] = str(out / name)
        written["fig5.png"] = str(fig5(agg, out / "fig5.png"))
        sections += ["## Table I", "", table1_markdown(agg), "LaTeX: [table1.tex](table1.tex)", "",
                     "## Table II (tau)", "", table2_markdown(agg), "LaTeX: [table2.tex](table2.tex)", "",
                     "## Fig. 5: peeled fraction", "", "![Fig. 5](fig5.png)", ""]
    curves = [c for c in (read_run_curves(r) for r in runs) if c is not None]
    if curves:
        written["training_curves.png"] = str(training_curves(curves, out / "training_curves.png"))
        sections += ["## Training curves", "", "![training curves](training_curves.png)", "",
                     "Runs: " + ", ".join(f"`{c['run']}`" for c in curves), ""]
    elif runs:
        sections += ["## Training curves", "", "The runs have no CSV logs (train with logger=csv).", ""]
    sections += ["## Inputs", ""] + [f"- `{e['path']}`" for e in evaluations] + [""]
    (out / "index.md").write_text("\n".join(sections))
    written["index.md"] = str(out / "index.md")
    numbers = {f"{m}|tau={t}|case{c}": v for (m, t, c), v in sorted(agg.items(), key=lambda kv: str(kv[0]))}
    report = {"out": str(out), "written": written, "evaluations": len(evaluations), "runs": len(runs),
              "numbers": numbers}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report


README_BEGIN = "<!-- velcro-report:begin (generated by python -m velcro_rl.report --readme; do not edit) -->"
README_END = "<!-- velcro-report:end -->"


def update_readme(readme: str | Path, report: dict) -> Path:
    """Replace the block between :data:`README_BEGIN` and :data:`README_END` in ``readme`` with the
    report's Table I and its figures (linked relative to the README). The markers must be present
    once each; nothing else in the file changes."""
    readme = Path(readme)
    text = readme.read_text()
    if text.count(README_BEGIN) != 1 or text.count(README_END) != 1 or text.index(README_BEGIN) > text.index(README_END):
        raise ValueError(f"{readme}: needs one {README_BEGIN!r} line followed by one {README_END!r} line")
    out = Path(report["out"]).resolve()
    rel = Path(os.path.relpath(out, readme.resolve().parent))
    written = report["written"]
    block = [README_BEGIN, ""]
    if "table1.md" in written:
        block += [Path(written["table1.md"]).read_text().rstrip("\n"), ""]
    if "fig5.png" in written:
        block += [f"![Fig. 5: peeled fraction per method and case]({(rel / 'fig5.png').as_posix()})", ""]
    if "training_curves.png" in written:
        block += [f"![training curves]({(rel / 'training_curves.png').as_posix()})", ""]
    block.append(README_END)
    head, rest = text.split(README_BEGIN, 1)
    tail = rest.split(README_END, 1)[1]
    readme.write_text(head + "\n".join(block) + tail)
    return readme


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``velcro-report``)."""
    ap = argparse.ArgumentParser(prog="python -m velcro_rl.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="evaluation JSON files, training run folders, or folders of them")
    ap.add_argument("--out", default="report", help="output folder (default: report/)")
    ap.add_argument("--readme", default=None,
                    help="also rewrite the marked block of this Markdown file (the project's README.md) with Table I "
                         "and the figures")
    args = ap.parse_args(argv)
    try:
        report = build_report(args.results, args.out)
        if args.readme is not None:
            update_readme(args.readme, report)
    except (FileNotFoundError, ValueError) as err:
        print(f"velcro_rl.report: {err}", file=sys.stderr)
        return 2
    print(json.dumps({k: report[k] for k in ("out", "evaluations", "runs")} | {"written": sorted(report["written"])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
