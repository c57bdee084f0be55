"""The report app on real evaluation JSON (the committed results/touch files) and a tiny training run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from velcro_rl import report as rep

ROOT = Path(__file__).resolve().parents[1]
TOUCH = ROOT / "results" / "touch"


def test_report_tables_from_real_evaluations(tmp_path):
    # the 45- and 95-minute evaluations of the same two runs: each run counts once, at its latest checkpoint
    files = [TOUCH / f"multistep_{obs}_case2{tag}.json" for obs in ("full", "no_force") for tag in ("", "_95min")]
    out = rep.build_report(files, tmp_path / "report")
    table1 = (tmp_path / "report" / "table1.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table1.splitlines() if line.startswith("| Multi")}
    want = {}
    for obs in ("full", "no_force"):
        data = json.loads((TOUCH / f"multistep_{obs}_case2_95min.json").read_text())
        want[obs] = data["summary"]
    assert f"| {100 * want['full']['eta']:.0f} % (92 %) |" in rows["Multi-step DRQN"]
    assert f"| {100 * want['no_force']['eta']:.0f} % (70 %) |" in rows["Multi-step DRQN w/o force"]
    assert f"{want['full']['G']:.1f} (206)" in rows["Multi-step DRQN"]
    table2 = (tmp_path / "report" / "table2.md").read_text()
    assert f"| 8 | - (98 %) | {100 * want['full']['eta']:.0f} % (92 %) | - (85 %) |" in table2
    assert r"\begin{tabular}" in (tmp_path / "report" / "table1.tex").read_text()
    assert (tmp_path / "report" / "fig5.png").stat().st_size > 5000
    index = (tmp_path / "report" / "index.md").read_text()
    assert "## Table I" in index and "fig5.png" in index
    assert out["evaluations"] == 4


def test_report_training_curves_from_a_run(tmp_path):
    from test_resume import _tiny_cfg

    from velcro_rl.train import Trainer

    cfg = _tiny_cfg(tmp_path, frames=60)
    cfg["logger"] = {"backend": "csv"}
    t = Trainer(cfg, run_dir=tmp_path / "run")
    t.run()
    t.close()
    curves = rep.read_run_curves(tmp_path / "run")
    assert curves is not None and curves["episodes"].size >= 3 and curves["group"].startswith("multistep-full")
    out = rep.build_report([tmp_path / "run"], tmp_path / "report")
    assert "training_curves.png" in out["written"] and (tmp_path / "report" / "training_curves.png").is_file()


def test_report_cli_errors_clearly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.report", str(tmp_path / "missing")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "no such file or folder" in proc.stderr
    (tmp_path / "empty").mkdir()
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.report", str(tmp_path / "empty")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "no evaluation JSON or training run" in proc.stderr


@pytest.mark.parametrize("agent,obs,tau,key", [("geom_greedy", None, None, "geom_greedy"),
                                               ("multistep", "no_force", 8, "multistep/no_force")])
def test_evaluation_key(agent, obs, tau, key):
    r = {"agent": agent, "case": 1, "summary": {"eta": 1.0}}
    if obs:
        r.update(obs=obs, tau=tau)
    assert rep.evaluation_key(r) == (key, tau)


def test_readme_block_is_generated_from_the_report(tmp_path):
    """--readme rewrites only the marked block: Table I and the figure links, relative to the README."""
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n\n{rep.README_BEGIN}\nstale table\n{rep.README_END}\n\nafter\n")
    files = [TOUCH / f"multistep_{obs}_case2_95min.json" for obs in ("full", "no_force")]
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.report", *map(str, files), "--out",
                           str(tmp_path / "docs" / "report"), "--readme", str(readme)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n\n") and text.endswith("\n\nafter\n") and "stale table" not in text
    table = (tmp_path / "docs" / "report" / "table1.md").read_text().rstrip("\n")
    assert table in text and "](docs/report/fig5.png)" in text
    (tmp_path / "plain.md").write_text("no markers\n")
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.report", *map(str, files), "--out",
                           str(tmp_path / "r2"), "--readme", str(tmp_path / "plain.md")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "velcro-report:begin" in proc.stderr
    assert (tmp_path / "plain.md").read_text() == "no markers\n"


def test_report_refuses_two_disagreeing_reports_of_one_baseline(tmp_path):
    """Two vision-greedy evaluations of one case and seed (two estimators) in one folder: an error that
    names both files, not the first one found; an exact copy of a report is one report."""
    shipped = json.loads((ROOT / "results" / "baselines" / "vision_greedy_case1.json").read_text())
    folder = tmp_path / "results"
    (folder / "copy").mkdir(parents=True)
    (folder / "vision_greedy_case1.json").write_text(json.dumps(shipped))
    (folder / "copy" / "vision_greedy_case1.json").write_text(json.dumps(shipped))
    out = rep.build_report([folder], tmp_path / "report")
    assert out["evaluations"] == 2
    row = next(line for line in (tmp_path / "report" / "table1.md").read_text().splitlines() if "Vision" in line)
    assert f"| {100 * shipped['summary']['eta']:.0f} % (100 %) |" in row and "runs]" not in row
    other = dict(shipped, summary=dict(shipped["summary"], eta=shipped["summary"]["eta"] - 0.1))
    (folder / "another_estimator").mkdir()
    (folder / "another_estimator" / "vision_greedy_case1.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="disagree: .*another_estimator"):
        rep.build_report([folder], tmp_path / "report2")


def test_checkpoint_curves_become_a_figure_and_a_table(tmp_path):
    """The learning study's curve files (studies/learning/checkpoint_curve.py) are found, grouped into
    arms by their label without the seed, and tabulated checkpoint by checkpoint."""
    import json as _json

    def curve(label, points):
        return {"study": "checkpoint_curve", "run": f"outputs/study/{label}", "label": label, "cases": [2, 3],
                "episodes": 100, "curve": [{"minutes": m, "decisions": d, "eta_case2": e2, "eta_case3": e3}
                                            for m, d, e2, e3 in points]}

    results = tmp_path / "results"
    results.mkdir()
    (results / "a_s0.json").write_text(_json.dumps(curve("base_s0", [(15.0, 30000, 0.41, 0.22), (30.1, 61000, 0.63, 0.4)])))
    (results / "b_s0.json").write_text(_json.dumps(curve("upb18_s0", [(15.2, 25000, 0.5, 0.31)])))
    (results / "unrelated.json").write_text(_json.dumps({"study": "something else", "curve": [1]}))
    report = rep.build_report([results], tmp_path / "out")
    assert report["test_curves"] == 2 and report["evaluations"] == 0
    table = (tmp_path / "out" / "test_curves.md").read_text().splitlines()
    assert table[2:] == ["| base | base_s0 | 15.0 | 30000 | 41 % | 22 % |", "| base | base_s0 | 30.1 | 61000 | 63 % | 40 % |",
                         "| upb18 | upb18_s0 | 15.2 | 25000 | 50 % | 31 % |"]
    assert (tmp_path / "out" / "test_curves.png").stat().st_size > 10_000
    assert "## Test success against training minutes" in (tmp_path / "out" / "index.md").read_text()


def test_fig5_stacks_each_methods_peeled_fractions_per_case():
    """Fig. 5 read back from its Figure: per case panel, one row per method in Table I's order, five
    stacked bars whose widths are the aggregate's peeled-fraction bins (in %) and whose lefts are the
    bins below; a method without this case is an empty row."""
    from velcro_rl.evaluation.metrics import PEELED_BIN_LABELS
    from velcro_rl.reporting.figures import fig5_figure

    hists = {("geom_greedy", None, 1): [0.0, 0.0, 0.0, 0.05, 0.95], ("geom_greedy", None, 2): [0.0, 0.0, 0.1, 0.1, 0.8],
             ("geom_greedy", None, 3): [0.0, 0.1, 0.1, 0.2, 0.6], ("open_loop", None, 1): [0.5, 0.2, 0.15, 0.1, 0.05],
             ("multistep/full", 8, 2): [0.04, 0.06, 0.1, 0.3, 0.5], ("multistep/full", 2, 2): [1.0, 0.0, 0.0, 0.0, 0.0]}
    agg = {key: {"eta": 0.5, "t_f": 100.0, "G": 100.0, "peeled_hist": h, "runs": 1, "episodes": 20}
           for key, h in hists.items()}
    methods = [("Geom-greedy (full obs.)", "geom_greedy", None), ("Open loop", "open_loop", None),
               ("Multi-step DRQN", "multistep/full", 8)]  # Table I's order; tau = 2 is no Table I row
    fig = fig5_figure(agg)
    try:
        axes = fig.axes
        assert [ax.get_title() for ax in axes] == ["Test case 1", "Test case 2", "Test case 3"]
        for case, ax in zip((1, 2, 3), axes):
            assert ax.get_xlabel() == "episodes (%)" and ax.get_xlim() == (0.0, 100.0)
            rows = [ax.yaxis.get_major_formatter()(t) for t in ax.get_yticks()]
            assert rows == [label for label, _m, _t in methods] and ax.yaxis_inverted()  # Table I's order, top down
            assert len(ax.containers) == len(PEELED_BIN_LABELS)
            for row, (_label, method, tau) in enumerate(methods):
                want = 100 * np.array(hists.get((method, tau, case), [0.0] * 5))
                bars = [container.patches[row] for container in ax.containers]
                assert np.allclose([b.get_width() for b in bars], want), (case, method)
                lefts = np.concatenate([[0.0], np.cumsum(want)[:-1]])
                assert np.allclose([b.get_x() for b in bars], lefts), (case, method)
                assert all(np.isclose(b.get_y() + b.get_height() / 2, row) for b in bars)
        assert [t.get_text() for t in axes[-1].get_legend().get_texts()] == [f"{b} %" for b in PEELED_BIN_LABELS]
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_training_curves_draw_each_groups_mean_and_range_over_its_runs():
    """The training curves read back from their Figure: per panel (success / return against episodes /
    minutes) one line per group at the mean over its runs, a band from their min to their max for a
    group of several runs, none for a single run; the axis labels and the legend's run counts."""
    from velcro_rl.reporting.figures import training_curves_figure

    x = np.linspace(0.0, 100.0, 60)  # on the figure's 60-point grid

    def run(name, group, success, ret, xs=x):
        return {"run": name, "name": name, "group": group, "episodes": xs, "minutes": xs / 10,
                "success": success(xs), "return": ret(xs)}

    curves = [run("a-s0", "a", lambda v: 0.002 * v, lambda v: 2 * v),
              run("a-s1", "a", lambda v: 0.002 * v + 0.3, lambda v: 3 * v),
              run("b-s0", "b", lambda v: np.full(v.shape, 0.9), lambda v: np.full(v.shape, 150.0), xs=x / 2)]
    want = {"success": (0.002 * x + 0.15, 0.002 * x, 0.002 * x + 0.3), "return": (2.5 * x, 2 * x, 3 * x)}
    fig = training_curves_figure(curves)
    try:
        panels = [("episodes", "success", "training episodes", "training success rate"),
                  ("minutes", "success", "training wall time (min)", "training success rate"),
                  ("episodes", "return", "training episodes", "training return (hooks)"),
                  ("minutes", "return", "training wall time (min)", "training return (hooks)")]
        for ax, (x_key, y_key, x_label, y_label) in zip(fig.axes, panels):
            assert (ax.get_xlabel(), ax.get_ylabel()) == (x_label, y_label)
            (line_a, line_b) = ax.get_lines()
            scale = 1.0 if x_key == "episodes" else 0.1
            mean, low, high = want[y_key]
            assert np.allclose(line_a.get_xdata(), scale * x)
            # the interior (the edge points average a one-sided window)
            assert np.allclose(line_a.get_ydata()[1:-1], mean[1:-1]), (x_key, y_key)
            assert np.allclose(line_b.get_xdata(), scale * x / 2)
            assert np.allclose(line_b.get_ydata(), 0.9 if y_key == "success" else 150.0)
            (band,) = ax.collections  # group b (one run) has none
            vertices = band.get_paths()[0].vertices
            for g, lo, hi in zip(scale * x[1:-1], low[1:-1], high[1:-1]):
                ys = vertices[np.isclose(vertices[:, 0], g), 1]
                assert np.isclose(ys.min(), lo) and np.isclose(ys.max(), hi), (x_key, y_key, g)
        assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["a (2 runs)", "b (1 run)"]
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_checkpoint_success_plot_draws_each_run_and_its_arms_mean():
    """The test-curve figure read back: per case panel each run's points (in %), each arm's mean over
    its runs checkpoint by checkpoint, and the paper's multi-step DRQN line."""
    from velcro_rl.reporting.figures import checkpoint_success_plot

    def curve(arm, seed, points):
        return {"arm": arm, "label": f"{arm}_s{seed}", "cases": [2, 3], "episodes": 100,
                "curve": [{"minutes": m, "eta_case2": e2, "eta_case3": e3} for m, e2, e3 in points]}

    curves = [curve("base", 0, [(15.0, 0.4, 0.2), (30.0, 0.6, 0.4)]),
              curve("base", 1, [(16.0, 0.5, 0.1), (32.0, 0.8, 0.3)]),
              curve("upb", 0, [(14.0, 0.3, 0.25)])]
    fig = checkpoint_success_plot(curves)
    try:
        assert [ax.get_title() for ax in fig.axes] == [f"test case {c}, first 100 geometries" for c in (2, 3)]
        for ax, case, paper_eta in zip(fig.axes, (2, 3), (0.92, 0.85)):
            key = f"eta_case{case}"
            base0, base1, base_mean, upb0, upb_mean, paper_line = ax.get_lines()
            for line, pts in ((base0, curves[0]["curve"]), (base1, curves[1]["curve"]), (upb0, curves[2]["curve"])):
                assert np.allclose(line.get_xdata(), [p["minutes"] for p in pts])
                assert np.allclose(line.get_ydata(), [100 * p[key] for p in pts])
            rows = [[(p["minutes"], p[key]) for p in c["curve"]] for c in curves[:2]]
            assert np.allclose(base_mean.get_xdata(), [(a[0] + b[0]) / 2 for a, b in zip(*rows)])
            assert np.allclose(base_mean.get_ydata(), [50 * (a[1] + b[1]) for a, b in zip(*rows)])
            assert np.allclose(upb_mean.get_ydata(), upb0.get_ydata())
            assert base_mean.get_color() == base0.get_color() and upb_mean.get_color() != base_mean.get_color()
            assert np.allclose(paper_line.get_ydata(), 100 * paper_eta)
        assert fig.axes[0].get_ylabel() == "greedy success (%)"
        assert fig.axes[0].get_xlabel() == "training wall time (min)"
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
