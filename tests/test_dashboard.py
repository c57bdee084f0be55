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


def test_wandb_run_metadata_and_a_resume_into_the_same_run_read_back(tmp_path, monkeypatch):
    """A real-simulator run with logger=wandb (offline): its group, job type (the run name without the
    seed) and tags in the W&B run record, and a resume= continuing the same run id to the new budget."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_resume import _tiny_cfg

    from velcro_rl.train import Trainer
    from velcro_rl.training.logger import read_wandb_offline

    monkeypatch.setenv("WANDB_MODE", "offline")
    run = tmp_path / "run"
    cfg = _tiny_cfg(run, frames=40)
    cfg.pop("env_factory")
    cfg["env"] = {"name": "case2", "tau": 2, "norm_steps": 10, "task_kwargs": {"max_actions": 12}}
    cfg["train"].update({"learning_starts": 10, "updates_per_batch": 1})
    cfg["eval"] = {"every_frames": 20, "episodes": 1}
    cfg["logger"] = {"backend": "wandb", "group": "table1", "tags": ["mine"]}
    first = Trainer(cfg, run_dir=run)
    first.run()
    first.close()
    record = read_wandb_offline(run)
    assert record["complete"] and record["group"] == "table1"
    assert first.exp_name == "multistep-full-tau2-case2-s0" and record["job_type"] == "multistep-full-tau2-case2"
    assert record["tags"] == ["mine", "agent:multistep", "obs:full", "tau:2", "env:case2"]
    assert set(record["summary"]["eval/case2/eta"]) == {"max", "last"}
    resumed = Trainer({"resume": str(run)}, overrides=["resume=x", "train.total_frames=60"])
    resumed.run()
    resumed.close()
    folders = sorted((run / "wandb").glob("offline-run-*"))
    assert len(folders) == 2 and all(f.name.endswith(f"-{first.run_id}") for f in folders)
    again = read_wandb_offline(run)  # the newest file: the resumed run's
    assert again["group"] == "table1" and again["job_type"] == record["job_type"]
    assert max(row["time/decisions"] for row in again["history"] if "time/decisions" in row) == 60


def test_wandb_summary_keeps_the_best_and_the_last_validation(tmp_path, monkeypatch):
    from velcro_rl.training.logger import MetricLogger, read_wandb_offline

    monkeypatch.setenv("WANDB_MODE", "offline")
    log = MetricLogger("wandb", tmp_path / "run", exp_name="best-test")
    log.summarize_best(["eval/case2/eta"])
    for step, eta in ((10, 0.3), (20, 0.7), (30, 0.4)):
        log.log({"eval/case2/eta": eta, "eval/case2/G": 100 * eta}, step=step)
    log.close()
    summary = read_wandb_offline(tmp_path / "run")["summary"]
    assert summary["eval/case2/eta"] == {"max": 0.7, "last": 0.4}
    assert summary["eval/case2/G"] == 40.0  # an ordinary metric keeps its last value


def test_tensorboard_resume_purges_what_came_after_the_checkpoint(tmp_path):
    """A killed run logged steps 10-40 but checkpointed at 20: the resumed run's writer purges 30 and 40,
    so a reader sees the resumed run's values there, each step once."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from velcro_rl.training.logger import MetricLogger

    first = MetricLogger("tensorboard", tmp_path / "run", exp_name="tb")
    for step in (10, 20, 30, 40):
        first.log({"train/loss": float(step)}, step=step)
    first.close()
    resumed = MetricLogger("tensorboard", tmp_path / "run", exp_name="tb", resume_step=20)
    for step in (30, 40, 50):
        resumed.log({"train/loss": -float(step)}, step=step)
    resumed.close()
    events = EventAccumulator(str(tmp_path / "run" / "logs" / "tb"))
    events.Reload()
    got = [(e.step, e.value) for e in events.Scalars("train/loss")]
    assert got == [(10, 10.0), (20, 20.0), (30, -30.0), (40, -40.0), (50, -50.0)]
