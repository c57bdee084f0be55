"""Run ``python <args>`` from the repository root as a user would, for the app tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_python(args, timeout: float = 400) -> subprocess.CompletedProcess:
    """``python *args`` in the repository root, one torch thread, full Hydra errors; output captured."""
    env = dict(os.environ, OMP_NUM_THREADS="1", HYDRA_FULL_ERROR="1")
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
