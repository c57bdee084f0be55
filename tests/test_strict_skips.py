"""CI fails on a skipped test (``tests/strict_skips.py``, enabled by ``.ci/run``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _run(tmp_path: Path, strict: bool) -> subprocess.CompletedProcess:
    (tmp_path / "test_planted.py").write_text(
        "import pytest\n\ndef test_runs():\n    pass\n\n@pytest.mark.skip(reason='planted skip')\ndef test_skipped():\n    pass\n")
    env = {k: v for k, v in os.environ.items() if k != "VELCRO_STRICT_SKIPS"}
    env["PYTHONPATH"] = str(TESTS)
    if strict:
        env["VELCRO_STRICT_SKIPS"] = "1"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "strict_skips", "-p", "no:cacheprovider",
                           "test_planted.py"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
                          check=False)


def test_a_skip_fails_the_run_under_ci_and_names_the_test(tmp_path):
    proc = _run(tmp_path, strict=True)
    assert proc.returncode == 1 and "test_planted.py::test_skipped: Skipped: planted skip" in proc.stdout


def test_a_skip_is_only_a_skip_outside_ci(tmp_path):
    assert _run(tmp_path, strict=False).returncode == 0


def test_ci_turns_it_on():
    assert "export VELCRO_STRICT_SKIPS=1" in (TESTS.parent / ".ci" / "run").read_text()
