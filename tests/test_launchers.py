"""Hydra launchers on the real app: joblib runs a sweep's jobs at once, submitit_local runs the Slurm path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["-m", "experiment=smoke", "agent=reactive,singlestep", "logger=none", "train.total_frames=100",
         "checkpoint.every_frames=0"]


def _sweep(tmp_path: Path, launcher: str) -> tuple[subprocess.CompletedProcess, list[Path]]:
    cmd = [sys.executable, "-m", "velcro_rl.train", *SWEEP, f"hydra/launcher={launcher}",
           f"hydra.sweep.dir={tmp_path / launcher}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    return proc, sorted(p.parent for p in (tmp_path / launcher).rglob("summary.json"))


def _window(run_dir: Path) -> tuple[float, float]:
    """(start, end) of a job: its config is written when it starts, its summary when it ends."""
    return (run_dir / "config.yaml").stat().st_mtime, (run_dir / "summary.json").stat().st_mtime


def test_joblib_launcher_runs_both_jobs_at_once(tmp_path):
    proc, runs = _sweep(tmp_path, "joblib")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [r.name.split("_")[1] for r in runs] == ["reactive", "singlestep"]
    for run in runs:
        assert json.loads((run / "summary.json").read_text())["counters"]["frames"] >= 100
    (a0, a1), (b0, b1) = (_window(r) for r in runs)
    assert a0 < b1 and b0 < a1, "the two jobs did not overlap in time"


def test_submitit_local_launcher_completes_with_its_logs(tmp_path):
    proc, runs = _sweep(tmp_path, "submitit_local")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(runs) == 2
    logs = list((tmp_path / "submitit_local" / ".submitit").rglob("*_log.out"))
    assert len(logs) == 2 and all(log.stat().st_size > 0 for log in logs)


def test_slurm_presets_compose():
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.train", "--cfg", "hydra", "-p", "hydra.launcher",
                           "hydra/launcher=slurm_cpu", "hydra.launcher.partition=cpu"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "SlurmLauncher" in proc.stdout and "partition: cpu" in proc.stdout and "cpus_per_task: 4" in proc.stdout
