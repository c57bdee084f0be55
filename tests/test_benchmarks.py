"""Smoke test of the simulator benchmarks: both scripts run tiny (``--quick``) as subprocesses and end
with one JSON line holding the expected headline keys."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, timeout: float = 50.0) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / script), "--quick", *args],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"{script} printed nothing"
    return json.loads(lines[-1])  # strict JSON: NaN/inf never appear


@pytest.mark.timeout(60)
def test_fidelity_quick(tmp_path):
    result = _run("fidelity.py", "--out", str(tmp_path))
    assert result["benchmark"] == "fidelity" and result["quick"] is True
    for key in ("baselines", "void", "cone", "ambiguity", "machine", "wall_s"):
        assert key in result, key
    for policy in ("geom_greedy", "open_loop"):
        for case in ("case1", "case2", "case3"):
            s = result["baselines"][policy][case]
            assert set(s) >= {"eta", "t_f", "G", "hist", "counts"}
            assert len(s["hist"]) == 5 and abs(sum(s["hist"]) - 1.0) < 1e-9
            assert 0.0 <= s["eta"] <= 1.0
    void = result["void"]
    assert len(void["weak_share"]) == len(void["etas"])
    assert void["settle_broken"] == [0] * len(void["etas"]), "pre-peeled states must hold still"
    assert set(result["cone"]) == {"flat", "cylinder_r0.9"}
    assert result["ambiguity"]["peel_median_N"] is not None
    for name in ("baselines.png", "void_map.png", "cone.png", "fidelity.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    details = json.loads((tmp_path / "fidelity.json").read_text())
    assert len(details["details"]["baselines"]["episodes"]) == 6


@pytest.mark.timeout(60)
def test_sim_speed_quick():
    result = _run("sim_speed.py")
    assert result["benchmark"] == "sim_speed"
    case = result["cases"]["case1"]
    for key in ("load_s", "reset_s", "action_ms", "episode_s", "mj_step_us", "mujoco_steps_per_action",
                "strip_solves_per_action", "strip_solve_ms"):
        assert key in case, key
    assert case["action_ms"] > 0 and case["mj_step_us"] > 0
    assert case["episode_s"] >= case["max_actions"] * case["action_ms"] / 1000
