"""Dashboard-facing metrics: validation per named env (eval/<env>/...), run tags, bad eval.envs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_resume import _tiny_cfg  # noqa: E402

from velcro_rl.training.logger import read_csv_scalars  # noqa: E402
from velcro_rl.train import Trainer, run_tags  # noqa: E402


def test_validation_on_several_envs_logs_each_under_its_name(tmp_path):
    cfg = _tiny_cfg(tmp_path, frames=20)
    cfg["logger"] = {"backend": "csv"}
    cfg["eval"] = {"every_frames": 0, "episodes": 1, "envs": ["case1", "case3"]}
    t = Trainer(cfg, run_dir=tmp_path / "run")
    summary = t.run()
    t.close()
    scalars = read_csv_scalars(tmp_path / "run" / "logs")
    for env in ("case1", "case3"):
        assert [s for s, _ in scalars[f"eval/{env}/eta"]] == [20]
        assert f"eval/{env}/G" in scalars
    assert "eval/eta" not in scalars
    assert set(summary["last_eval"]["envs"]) == {"case1", "case3"} and summary["last_eval"]["env"] == "case1"


def test_unknown_validation_env_is_refused_by_name(tmp_path):
    cfg = _tiny_cfg(tmp_path)
    cfg["eval"] = {"envs": ["case1", "case9"]}
    with pytest.raises(ValueError, match=r"eval.envs: unknown environment\(s\) \['case9'\]"):
        Trainer(cfg, run_dir=tmp_path / "run").build()


def test_run_tags_name_agent_obs_tau_env():
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"agent": {"name": "multistep"}, "env": {"obs": "no_force", "tau": 4, "name": "train"}})
    assert run_tags(cfg) == ["agent:multistep", "obs:no_force", "tau:4", "env:train"]


def test_wandb_close_returns_once_the_offline_run_is_on_disk(tmp_path, monkeypatch):
    """wandb.finish() (0.31, offline) can return before its service has written the run file
    (measured under load: 1 of 5 runs held only the 7-byte header when it returned). close()
    must wait for the exit record; the waiter must also tell a torn file from a complete one."""
    import shutil
    import threading

    from velcro_rl.training.logger import MetricLogger, read_wandb_offline, wait_for_wandb_file

    monkeypatch.setenv("WANDB_MODE", "offline")
    log = MetricLogger("wandb", tmp_path / "run", exp_name="close-test")
    log.log({"train/loss": 1.5}, step=10)
    log.close()
    run = read_wandb_offline(tmp_path / "run")
    assert run["complete"] and [row["train/loss"] for row in run["history"] if "train/loss" in row] == [1.5]

    (done,) = (tmp_path / "run").glob("wandb/offline-run-*/run-*.wandb")
    torn = tmp_path / "torn" / "run-torn.wandb"
    torn.parent.mkdir()
    torn.write_bytes(done.read_bytes()[:7])  # what finish() had left on disk in the failing runs
    assert not wait_for_wandb_file(torn, timeout_s=0.3)
    assert not read_wandb_offline(torn.parent)["complete"]
    torn.write_bytes(done.read_bytes()[: done.stat().st_size // 2])  # cut inside a record, mid-write
    assert not wait_for_wandb_file(torn, timeout_s=0.3)
    assert not read_wandb_offline(torn.parent)["complete"]
    writer = threading.Timer(0.5, shutil.copyfile, args=(done, torn))  # the service catching up
    writer.start()
    try:
        assert wait_for_wandb_file(torn, timeout_s=20)
    finally:
        writer.cancel()
