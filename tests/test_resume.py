"""Checkpoints survive kills, corrupt ones fail clearly, and resume continues exactly.

The end-to-end test SIGKILLs a training process mid-run (wherever it happens to be: collecting,
updating, logging or checkpointing), resumes it from its run directory, and checks that counters
and replay size continue from the last checkpoint and that the CSV logs hold every step exactly
once.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from velcro_rl.utils import checkpoint as ck
from velcro_rl.training.logger import read_csv_scalars, truncate_csv_scalars

ROOT = Path(__file__).resolve().parents[1]
FAKE = "app_fakes:fake_load"
FPB = 20


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), str(ROOT), env.get("PYTHONPATH", "")])
    env["HYDRA_FULL_ERROR"] = "1"
    return env


def _events(run_dir: Path) -> list[dict]:
    path = run_dir / "events.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass  # a line torn by the kill
    return out


@pytest.mark.timeout(240)
def test_sigkill_then_resume_continues_exactly(tmp_path):
    run_dir = tmp_path / "run"
    common = [
        "logger=csv", f"env_factory={FAKE}", "+env.task_kwargs.time_limit=12", "env.norm_steps=10",
        "train.progress=false", f"train.frames_per_batch={FPB}", "train.learning_starts=20",
        "train.updates_per_batch=1", "replay.batch_size=8", "eval.episodes=1", "eval.every_frames=60",
        "checkpoint.every_frames=40", "checkpoint.every_minutes=null", "agent.qnet.mlp_hidden=[32,32]",
        "agent.qnet.lstm_hidden=16", "agent.qnet.tactile_lstm_hidden=16", "agent.qnet.tactile_hidden=32",
        "agent.qnet.feature_dim=16",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "velcro_rl.train", "tau=2", "train.total_frames=100000", "train.max_minutes=null",
         f"hydra.run.dir={run_dir}", *common],
        cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 150
    try:
        while time.monotonic() < deadline:
            if sum(e["event"] == "checkpoint" for e in _events(run_dir)) >= 3:
                break
            if proc.poll() is not None:
                pytest.fail(f"training exited early:\n{proc.stderr.read()[-4000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("no checkpoints in time")
        time.sleep(0.3)  # land somewhere mid-iteration
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL

    latest = ck.latest_checkpoint(run_dir)
    state, _ = ck.load_checkpoint(run_dir)
    f_ckpt = state["counters"]["frames"]
    assert latest.name == f"step_{f_ckpt:012d}"
    # (the kill may land after the checkpoint was published but before its event line was written,
    # so compare with the checkpoint's own record)
    saved = {**{k: state["counters"][k] for k in ("frames", "episodes", "updates", "batches")},
             "replay_size": state["replay_size"], "replay_staged": state["replay_staged"]}
    before = read_csv_scalars(run_dir / "logs")
    assert max(s for s, _ in before["train/epsilon"]) >= f_ckpt  # logs went on past the checkpoint

    total = f_ckpt + 3 * FPB
    out = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", f"resume={run_dir}", f"train.total_frames={total}",
         f"hydra.run.dir={tmp_path / 'resume_hydra'}"],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=150,
    )
    assert out.returncode == 0, out.stderr[-5000:]

    events = _events(run_dir)
    resume = [e for e in events if e["event"] == "resume"]
    assert len(resume) == 1
    r = resume[0]
    for key, value in saved.items():
        assert r[key] == value, (key, r, saved)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["counters"]["frames"] == total
    assert summary["counters"]["batches"] == total // FPB
    assert summary["counters"]["restarts"] == 1
    assert summary["run_id"] == state["run_id"]

    scalars = read_csv_scalars(run_dir / "logs")
    steps = [s for s, _ in scalars["train/epsilon"]]
    assert steps == list(range(FPB, total + 1, FPB)), "duplicated or missing training steps"
    for name, rows in scalars.items():
        s = [step for step, _ in rows]
        assert s == sorted(set(s)), f"{name}: duplicated steps {s}"
    updates = [v for _, v in scalars["train/updates"]]
    assert updates == sorted(updates), "update counter went backwards across the resume"
    eval_steps = [s for s, _ in scalars["eval/train/eta"]]  # the default env
    # periodic evaluations every 60 decisions across the kill and the resume (the killed run's
    # evaluations after its checkpoint were cut, the resumed one kept the schedule), then one at the end
    assert all(b - a >= 60 for a, b in zip(eval_steps[:-2], eval_steps[1:-1])), eval_steps
    assert eval_steps[-1] == total


def _tiny_cfg(tmp_path, frames=40):
    return {
        "env_factory": FAKE,
        "env": {"name": "case1", "tau": 2, "norm_steps": 10, "task_kwargs": {"time_limit": 10}},
        "tau": 2,
        "agent": {"qnet": {"mlp_hidden": [16, 16], "lstm_hidden": 8, "tactile_lstm_hidden": 8,
                           "tactile_hidden": 16, "feature_dim": 8}},
        "replay": {"batch_size": 4},
        "train": {"total_frames": frames, "frames_per_batch": 10, "learning_starts": 10, "updates_per_batch": 2,
                  "progress": False},
        "eval": {"every_frames": 0, "episodes": 1},
        "checkpoint": {"every_frames": 0},
        "logger": {"backend": "none"},
    }


def test_resume_restores_every_component(tmp_path):
    import sys as _sys

    _sys.path.insert(0, str(ROOT / "tests"))
    from velcro_rl.train import Trainer

    a = Trainer(_tiny_cfg(tmp_path), run_dir=tmp_path)
    a.run()
    saved = a.state_dict()
    a.close()
    b = Trainer({"resume": str(tmp_path)}, overrides=["resume=x", "train.total_frames=60"])
    b.build()
    try:
        assert b.cfg.train.total_frames == 60 and b.cfg.env.tau == 2
        assert {k: v for k, v in b.counters.items() if k not in ("restarts", "traj_offset")} == {
            k: v for k, v in saved["counters"].items() if k not in ("restarts", "traj_offset")
        }
        assert b.resumed_replay == {"replay_size": saved["replay_size"], "replay_staged": saved["replay_staged"]}
        for key, value in saved["qnet"].items():
            assert torch.equal(b.qnet.state_dict()[key], value), key
        for key, value in saved["loss"].items():  # includes the target network
            assert torch.equal(b.loss_module.state_dict()[key], value), key
        assert b.target_updater.counter == saved["target_updater"]["counter"]
        opt_b, opt_a = b.optimizer.state_dict(), saved["optimizer"]
        for idx, st in opt_a["state"].items():
            for name, t in st.items():
                assert torch.equal(opt_b["state"][idx][name], t), (idx, name)
        assert b.schedule.state_dict() == saved["exploration"]
        for key in saved["norm_state"]:
            for stat, t in saved["norm_state"][key].items():
                assert torch.equal(b.norm_state[key][stat], t)
        assert b.run_id == saved["run_id"]
    finally:
        b.close()


def test_resume_rejects_group_change(tmp_path):
    from velcro_rl.train import apply_leaf_overrides, schema_config

    cfg = schema_config({})
    with pytest.raises(ValueError, match="agent"):
        apply_leaf_overrides(cfg, ["agent=reactive"])
    assert apply_leaf_overrides(cfg, ["train.max_minutes=5", "resume=/x"]).train.max_minutes == 5


def test_resume_rejects_a_changed_network():
    """The checkpoint's weights fix agent.qnet: a different value is refused by name; the same passes."""
    from velcro_rl.train import apply_leaf_overrides, schema_config

    cfg = schema_config({})
    with pytest.raises(ValueError, match="agent.qnet.symmetry"):
        apply_leaf_overrides(cfg, ["agent.qnet.symmetry=c4"])
    with pytest.raises(ValueError, match="agent.qnet.lstm_hidden"):
        apply_leaf_overrides(cfg, ["agent.qnet.lstm_hidden=64"])
    same = apply_leaf_overrides(cfg, [f"agent.qnet.lstm_hidden={cfg.agent.qnet.lstm_hidden}", "agent.qnet.symmetry=none"])
    assert same.agent.qnet.symmetry == "none"


def test_corrupt_checkpoint_gives_clear_error(tmp_path):
    ck.save_checkpoint(tmp_path, 1, {"x": torch.ones(3)})
    path = ck.save_checkpoint(tmp_path, 2, {"x": torch.zeros(3)})
    state, where = ck.load_checkpoint(tmp_path)
    assert where == path and torch.equal(state["x"], torch.zeros(3))
    blob = bytearray((path / ck.STATE_FILE).read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (path / ck.STATE_FILE).write_bytes(bytes(blob))
    with pytest.raises(ck.CheckpointError, match="corrupt"):
        ck.load_checkpoint(tmp_path)
    (path / ck.STATE_FILE).write_bytes(b"garbage")
    (path / ck.MANIFEST).unlink()
    with pytest.raises(ck.CheckpointError, match="cannot read"):
        ck.load_checkpoint(path)
    with pytest.raises(ck.CheckpointError, match="no checkpoint"):
        ck.load_checkpoint(tmp_path / "nothing-here")


def test_kill_during_save_keeps_previous_checkpoint(tmp_path):
    script = textwrap.dedent(
        f"""
        import os, signal, torch
        from velcro_rl.utils import checkpoint as ck
        ck.save_checkpoint({str(tmp_path)!r}, 1, {{"v": torch.tensor(1)}})
        def die(path):
            path.mkdir()
            (path / "half").write_bytes(b"x" * 1000)
            os.kill(os.getpid(), signal.SIGKILL)
        ck.save_checkpoint({str(tmp_path)!r}, 2, {{"v": torch.tensor(2)}}, extras={{"replay": die}})
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=_env(), capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    state, where = ck.load_checkpoint(tmp_path)
    assert int(state["v"]) == 1 and where.name == "step_000000000001"
    assert list((tmp_path / ck.CHECKPOINT_DIR).glob(".tmp-*")), "expected the torn temp dir"
    ck.save_checkpoint(tmp_path, 3, {"v": torch.tensor(3)})  # the next save cleans it up
    assert not list((tmp_path / ck.CHECKPOINT_DIR).glob(".tmp-*"))
    assert int(ck.load_checkpoint(tmp_path)[0]["v"]) == 3


def test_keep_prunes_old_checkpoints(tmp_path):
    for step in range(5):
        ck.save_checkpoint(tmp_path, step, {"s": step}, keep=2)
    names = sorted(p.name for p in (tmp_path / ck.CHECKPOINT_DIR).glob("step_*"))
    assert names == ["step_000000000003", "step_000000000004"]


def test_truncate_csv_scalars(tmp_path):
    d = tmp_path / "exp" / "scalars" / "train"
    d.mkdir(parents=True)
    (d / "loss.csv").write_text("10,1.0\n20,2.0\n30,3.0\n4")  # a torn last line
    assert truncate_csv_scalars(tmp_path, 20) == 2
    assert read_csv_scalars(tmp_path) == {"train/loss": [(10, 1.0), (20, 2.0)]}


@pytest.mark.timeout(120)
def test_sigterm_checkpoints_before_exit(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "velcro_rl.train", "logger=none", f"env_factory={FAKE}",
         "+env.task_kwargs.time_limit=12", "env.norm_steps=10", "train.progress=false", "train.frames_per_batch=10",
         "train.learning_starts=10", "train.updates_per_batch=1", "replay.batch_size=4", "eval.episodes=0",
         "train.total_frames=1000000", "checkpoint.every_frames=20", f"hydra.run.dir={run_dir}"],
        cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 90
    while not any(e["event"] == "checkpoint" for e in _events(run_dir)):
        assert proc.poll() is None, proc.stderr.read()[-4000:]
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM, proc.stderr.read()[-4000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["interrupted"] is True
    state, _ = ck.load_checkpoint(run_dir)
    assert state["counters"]["frames"] == summary["counters"]["frames"]


def _real_cfg(run_dir, frames):
    """The tiny config on the real simulator (case 2, tau 2), synchronous collection, replay saved."""
    cfg = _tiny_cfg(run_dir, frames=frames)
    cfg.pop("env_factory")
    cfg["env"] = {"name": "case2", "tau": 2, "norm_steps": 10}
    cfg["train"].update({"learning_starts": 10, "updates_per_batch": 2, "async_collection": False})
    cfg["checkpoint"] = {"every_frames": 0, "save_replay": True}
    return cfg


def test_resume_on_the_real_simulator_restores_every_part_generators_included(tmp_path):
    """A real-simulator run's final checkpoint, resumed: every part the run had is back as it was, the
    replay's stored decisions and the torch, numpy and python generators included (so the resumed run's
    first sampled slices and exploration draws are the ones the unbroken run would have made)."""
    import random

    import numpy as np

    from velcro_rl.train import Trainer

    a = Trainer(_real_cfg(tmp_path, frames=40), run_dir=tmp_path)
    a.run()
    saved = a.state_dict()
    rows = len(a.replay)
    first = a.replay.buffer._storage._storage[:rows].clone()
    a.close()
    b = Trainer({"resume": str(tmp_path)}, overrides=["resume=x", "train.total_frames=80"])
    b.build()
    try:
        assert {k: v for k, v in b.counters.items() if k not in ("restarts", "traj_offset")} == {
            k: v for k, v in saved["counters"].items() if k not in ("restarts", "traj_offset")}
        for key, value in saved["qnet"].items():
            assert torch.equal(b.qnet.state_dict()[key], value), key
        for key, value in saved["loss"].items():  # the target network too
            assert torch.equal(b.loss_module.state_dict()[key], value), key
        assert b.target_updater.counter == saved["target_updater"]["counter"]
        for idx, st in saved["optimizer"]["state"].items():
            for name, t in st.items():
                assert torch.equal(b.optimizer.state_dict()["state"][idx][name], t), (idx, name)
        assert b.schedule.state_dict() == saved["exploration"]
        assert b.resumed_replay == {"replay_size": saved["replay_size"], "replay_staged": saved["replay_staged"]}
        assert len(b.replay) >= rows > 0  # the unfinished episodes come after the stored ones
        restored = b.replay.buffer._storage._storage[:rows]
        for key in first.keys(True, True):
            assert torch.equal(restored.get(key), first.get(key)), key
        # the generators, as the checkpoint left them
        rng = saved["rng"]
        assert torch.equal(torch.get_rng_state(), rng["torch"])
        got, want = np.random.get_state(), rng["numpy"]
        assert got[0] == want[0] and np.array_equal(got[1], want[1]) and got[2:] == tuple(want[2:])
        assert random.getstate() == rng["python"]
    finally:
        b.close()
