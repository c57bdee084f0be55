"""A built wheel works outside the checkout: its configs and shipped models travel inside it.

``pip wheel .``, the wheel installed into a fresh folder (no dependencies: the test venv has them),
then, from a directory that is not the checkout, the README's two smallest jobs: a smoke training
run and a tactile-greedy evaluation with the shipped estimator. The package that runs must be the
installed one, not the checkout's.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory):
    """``(site folder, wheel path)``: the project's wheel, built and installed into a fresh folder."""
    root = tmp_path_factory.mktemp("wheel")
    # Build from a copy of the project's files (tracked or not ignored), as a fresh clone would: a build
    # in the checkout itself would leave build/ there, and stale modules in it would enter the wheel.
    source = root / "source"
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                            text=True, check=True).stdout.splitlines()
    for name in listed:
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(root / "dist"), str(source)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = (root / "dist").glob("velcro_rl-*.whl")
    site = root / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site),
                              str(wheel)], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-3000:]
    return site, wheel


def _run_elsewhere(site: Path, cwd: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_carries_the_configs_and_the_shipped_models(installed_wheel):
    _, wheel = installed_wheel
    names = set(zipfile.ZipFile(wheel).namelist())
    conf = {p.relative_to(REPO).as_posix() for p in (REPO / "conf").rglob("*.yaml")}
    models = {p.relative_to(REPO).as_posix() for p in (REPO / "pretrained").iterdir() if p.is_file()}
    missing = {f"velcro_rl/{n}" for n in conf | models} - names
    assert not missing, sorted(missing)
    modules = {p.relative_to(REPO).as_posix() for p in (REPO / "velcro_rl").rglob("*.py")}
    assert {n for n in names if n.endswith(".py")} == modules, "the wheel's modules are not the package's"


def test_the_installed_package_trains_and_evaluates_from_another_directory(installed_wheel, tmp_path):
    site, _ = installed_wheel
    where = _run_elsewhere(site, tmp_path, "-c", "import velcro_rl, velcro_rl.train as t; "
                           "print(velcro_rl.__file__); print(t.CONF_DIR)")
    assert where.returncode == 0, where.stderr[-3000:]
    module_file, conf = where.stdout.split()[-2:]
    assert Path(module_file).is_relative_to(site) and Path(conf) == site / "velcro_rl" / "conf", where.stdout

    train = _run_elsewhere(site, tmp_path, "-m", "velcro_rl.train", "experiment=smoke", "agent=reactive",
                           "train.total_frames=60", "hydra.run.dir=smoke_run")
    assert train.returncode == 0, train.stderr[-3000:]
    summary = json.loads(train.stdout.strip().splitlines()[-1])
    assert summary["frames"] >= 60 and Path(summary["run_dir"]) == tmp_path / "smoke_run", summary
    assert list((tmp_path / "smoke_run" / "checkpoints").glob("*/manifest.json")), "no checkpoint written"

    evaluate = _run_elsewhere(site, tmp_path, "-m", "velcro_rl.evaluate", "agent=tactile_greedy", "case=1",
                              "episodes=2", "progress=false", "hydra.run.dir=eval_run")
    assert evaluate.returncode == 0, evaluate.stderr[-3000:]
    report = json.loads(evaluate.stdout.strip().splitlines()[-1])
    assert report["episodes"] == 2 and report["agent"] == "tactile_greedy", report
    written = json.loads(Path(report["output"]).read_text())
    assert Path(written["estimator"]) == site / "velcro_rl" / "pretrained" / "tactile_estimator.pt", written["estimator"]
