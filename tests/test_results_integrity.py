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
