"""The report app on real evaluation JSON (the committed results/touch files) and a tiny training run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
