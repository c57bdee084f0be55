"""The committed evaluation results are what they say: each episode on its test case's fixed geometry.

Every JSON under ``results/`` written by the evaluate app (a ``case`` and ``episodes`` that carry
``index`` and ``geometry``) must hold, for episode ``index``, geometry ``index`` of
``test_set(case)``. The report's tables average these files, so one run on other geometries would
put a wrong figure in Table I without any error (it happened once: an open-loop case-2 file of
2026-12-15 held 100 geometries from outside the test set).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from velcro_rl.envs.geometry import test_set

RESULTS = Path(__file__).resolve().parents[1] / "results"


def _evaluation_files() -> list[Path]:
    files = []
    for path in sorted(RESULTS.rglob("*.json")):
        try:
            report = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        episodes = report.get("episodes") if isinstance(report, dict) else None
        if "case" in report and isinstance(episodes, list) and episodes and "geometry" in episodes[0]:
            files.append(path)
    return files


FILES = _evaluation_files()


def test_there_are_evaluation_files_to_check():
    assert len(FILES) >= 20, [str(f) for f in FILES]


@pytest.mark.parametrize("path", FILES, ids=[str(f.relative_to(RESULTS)) for f in FILES])
def test_each_episode_ran_on_its_test_set_geometry(path):
    report = json.loads(path.read_text())
    geometries = test_set(int(report["case"]))
    wrong = []
    for episode in report["episodes"]:
        expected, got = geometries[int(episode["index"])], episode["geometry"]
        same = (got["kind"] == expected.kind and np.allclose(got["offset"], expected.offset)
                and np.allclose(got["euler"], expected.euler)
                and (expected.kind != "cylinder" or np.isclose(got["radius"], expected.radius)))
        if not same:
            wrong.append(int(episode["index"]))
    assert not wrong, f"{path}: episodes {wrong[:10]} (of {len(wrong)}) are not on test case {report['case']}'s geometry"
    # "the first N geometries": the episodes are geometries 0..N-1, each once
    indices = sorted(int(e["index"]) for e in report["episodes"])
    assert indices == list(range(len(indices))), f"{path}: the episodes are not the test set's first {len(indices)}"


def _same(a, b, where: str = "") -> list[str]:
    """Paths where two JSON values differ (floats to 1e-9 relative: the summary's arithmetic, re-done)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _same(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{where}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        ok = a is not None and b is not None and np.isclose(a, b, rtol=1e-9, atol=1e-12)
        return [] if ok else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


@pytest.mark.parametrize("path", FILES, ids=[str(f.relative_to(RESULTS)) for f in FILES])
def test_each_summary_is_recomputed_from_its_episodes(path):
    """The table figures come from ``summary``: it must be what its own episodes give."""
    from velcro_rl.evaluation.metrics import EpisodeResult, summarize

    report = json.loads(path.read_text())
    time_limit = int((report.get("task_kwargs") or {}).get("max_actions", 200))
    recomputed = summarize([EpisodeResult.from_dict(e) for e in report["episodes"]], time_limit=time_limit)
    differences = _same(recomputed, report["summary"], "summary")
    assert not differences, f"{path}: the summary is not its episodes' summary: {differences[:5]}"


@pytest.mark.parametrize("case", [1, 2, 3])
def test_geom_greedy_episodes_replay_exactly(case):
    """The README's claim that results replay byte for byte: the first two committed GeomGreedy episodes
    of each case, run again on the real simulator, give the same records (geometry, outcome, return,
    finish time, action counts)."""
    from velcro_rl.evaluation.runner import evaluate_baseline, test_geometries

    report = json.loads((RESULTS / "baselines" / f"geom_greedy_case{case}.json").read_text())
    replayed = evaluate_baseline("geom_greedy", test_geometries(case, 2), seed=int(report["seed"]))
    for episode, committed in zip(replayed, report["episodes"][:2]):
        assert episode.to_dict() == committed


def test_the_readme_table_and_docs_report_are_what_the_report_command_makes(tmp_path):
    """Run the README's report command (its own words, into a temporary folder and a copy of the README):
    the tables must equal docs/report's and the README's generated block must be unchanged."""
    import re
    import shutil
    import subprocess
    import sys

    root = RESULTS.parent
    readme = (root / "README.md").read_text()
    match = re.search(r"^python -m velcro_rl\.report ((?:[^\n]*\\\n)*[^\n]*?) --out docs/report --readme README\.md$",
                      readme, flags=re.M)
    assert match, "the README no longer shows the report command that makes its block"
    args = match.group(1).replace("\\\n", " ")
    shutil.copy(root / "README.md", tmp_path / "README.md")
    cmd = f"{sys.executable} -m velcro_rl.report {args} --out {tmp_path / 'report'} --readme {tmp_path / 'README.md'}"
    proc = subprocess.run(["bash", "-c", cmd], cwd=root, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("table1.md", "table1.tex", "table2.md", "table2.tex"):
        assert (tmp_path / "report" / name).read_text() == (root / "docs" / "report" / name).read_text(), name
    regenerated = (tmp_path / "README.md").read_text()
    # the copy links figures relative to itself; the committed README links docs/report
    regenerated = regenerated.replace(f"{tmp_path / 'report'}", "docs/report").replace("](report/", "](docs/report/")
    assert regenerated == readme, "the README's generated block differs from what the report command makes"
