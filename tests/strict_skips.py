"""A pytest plugin that fails the run when any test was skipped and ``VELCRO_STRICT_SKIPS`` is set.

CI sets it (``.ci/run``): a skipped test passes silently otherwise, and a missing extra (torchvision,
Ray) or a missing checkout would drop whole files of claims from the suite without a red run.
Loaded by ``tests/conftest.py``; locally a skip stays a skip.
"""

from __future__ import annotations

import os

import pytest

ENV = "VELCRO_STRICT_SKIPS"


def pytest_sessionfinish(session, exitstatus):
    if not os.environ.get(ENV):
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter is not None else []
    if skipped:
        lines = [f"  {r.nodeid}: {r.longrepr[-1] if isinstance(r.longrepr, tuple) else r.longrepr}" for r in skipped]
        print(f"\n{ENV}: {len(skipped)} test(s) skipped, and skips fail this run:\n" + "\n".join(lines))
        if session.exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED
