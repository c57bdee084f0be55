"""Training runs stop cleanly on signals, notice dead or hung collector workers, and resume from the
command line users actually type (issue: clean stops and resume).

Each process test starts a real ``python -m velcro_rl.train`` in its own process group with
asynchronous collection (one collector worker process) on the real simulator (case 2, episodes of at
most 12 actions), and signals or kills it as a user, a terminal or a scheduler would.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_resume import _env
from velcro_rl.utils import checkpoint as ck
from velcro_rl.training.logger import read_events

ROOT = Path(__file__).resolve().parents[1]
FAKE = "app_fakes:fake_load"
RUN = [
    "logger=csv", "env=case2", "+env.task_kwargs.max_actions=12", "env.norm_steps=10",
    "train.progress=false", "train.frames_per_batch=10", "train.learning_starts=10", "train.updates_per_batch=1",
    "replay.batch_size=4", "eval.episodes=1", "eval.every_frames=200", "train.total_frames=1000000",
    "train.max_minutes=null", "checkpoint.every_frames=0", "checkpoint.every_minutes=null",
    "train.async_collection=true", "agent.qnet.mlp_hidden=[16,16]", "agent.qnet.lstm_hidden=8",
    "agent.qnet.tactile_lstm_hidden=8", "agent.qnet.tactile_hidden=16", "agent.qnet.feature_dim=8",
]


def _start(run_dir: Path, *extra: str) -> subprocess.Popen:
    """A training run in its own process group (as a shell job: Ctrl-C reaches the whole group)."""
    return subprocess.Popen(
        [sys.executable, "-m", "velcro_rl.train", *RUN, f"hydra.run.dir={run_dir}", *extra],
        cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )


def _wait_training(proc: subprocess.Popen, run_dir: Path, frames: int = 60, timeout: float = 150) -> list[int]:
    """Wait until the run has logged ``frames`` decisions; returns the collector worker pids."""
    deadline = time.monotonic() + timeout
    csv = run_dir / "logs"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"training exited early ({proc.returncode}):\n{proc.stderr.read()[-4000:]}")
        files = list(csv.rglob("train/epsilon.csv")) if csv.exists() else []
        if files:
            rows = [r for r in files[0].read_text().splitlines() if r.count(",") == 1]
            if rows and int(rows[-1].split(",")[0]) >= frames:
                pids = [p for e in read_events(run_dir) if e["event"] == "collector" for p in e["worker_pids"]]
                assert pids, "the run did not record its collector worker"
                return pids
        time.sleep(0.1)
    proc.kill()
    pytest.fail("the run did not get going in time")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_process_group_stops_with_checkpoint_and_resumes(tmp_path, sig):
    run_dir = tmp_path / "run"
    proc = _start(run_dir)
    workers = _wait_training(proc, run_dir)
    t_signal = time.time()
    os.killpg(proc.pid, sig)  # main process and collector worker alike
    try:
        code = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the run did not stop within 30 s of the signal")
    stderr = proc.stdout.read() + proc.stderr.read()  # Hydra logs to stdout
    assert code == 128 + sig, stderr[-4000:]
    assert time.time() - t_signal < 30
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["interrupted"] and summary["stop_signal"] == sig and summary["exit_status"] == 128 + sig
    latest = ck.latest_checkpoint(run_dir)
    manifest = json.loads((latest / ck.MANIFEST).read_text())
    assert manifest["time"] > t_signal, "the final checkpoint is older than the signal"
    state, _ = ck.load_checkpoint(run_dir)
    assert state["counters"]["frames"] == summary["counters"]["frames"]
    assert "resume=" in stderr  # tells the user how to go on
    time.sleep(0.5)
    assert not any(_alive(p) for p in workers), "a collector worker outlived the run"

    # the original command line plus resume= continues from the final checkpoint's counters
    frames = summary["counters"]["frames"]
    out = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", *RUN, f"hydra.run.dir={tmp_path / 'resume_hydra'}",
         f"resume={run_dir}", f"train.total_frames={frames + 20}"],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=150,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    resume = [e for e in read_events(run_dir) if e["event"] == "resume"]
    assert len(resume) == 1
    for key in ("frames", "episodes", "updates", "batches"):
        assert resume[0][key] == summary["counters"][key], key
    assert json.loads((run_dir / "summary.json").read_text())["counters"]["frames"] == frames + 20


@pytest.mark.timeout(200)
def test_second_sigint_exits_at_once_and_says_what_was_kept(tmp_path):
    import queue
    import threading

    run_dir = tmp_path / "run"
    proc = _start(run_dir, "checkpoint.every_frames=20")
    _wait_training(proc, run_dir)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    os.killpg(proc.pid, signal.SIGINT)
    # The second Ctrl-C only counts once the first was handled (two pending signals merge into one).
    deadline = time.monotonic() + 30
    while "stopping after this iteration" not in lines.get(timeout=max(0.1, deadline - time.monotonic())):
        pass
    os.killpg(proc.pid, signal.SIGINT)
    code = proc.wait(timeout=30)
    stderr = proc.stderr.read()
    assert code == 130, stderr[-4000:]
    assert "exiting now without a final checkpoint" in stderr
    assert "Kept: the checkpoint" in stderr and "resume=" in stderr
    state, where = ck.load_checkpoint(run_dir)  # what was kept is intact, and is what the message names
    assert f"{where} ({state['counters']['frames']} decisions)" in stderr


@pytest.mark.timeout(240)
@pytest.mark.parametrize("how", ["kill", "hang"])
def test_dead_or_hung_worker_stops_the_run_with_a_checkpoint(tmp_path, how):
    run_dir = tmp_path / "run"
    proc = _start(run_dir, "train.worker_timeout_s=5")
    workers = _wait_training(proc, run_dir)
    t0 = time.monotonic()
    os.kill(workers[0], signal.SIGKILL if how == "kill" else signal.SIGSTOP)
    try:
        code = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"the run hung after the collector worker was {how}ed")
    finally:
        if how == "hang" and _alive(workers[0]):
            os.kill(workers[0], signal.SIGKILL)
    stderr = proc.stdout.read() + proc.stderr.read()
    assert code == 1, stderr[-4000:]
    assert time.monotonic() - t0 < 60
    summary = json.loads((run_dir / "summary.json").read_text())
    expected = "exited with code -9" if how == "kill" else "no answer from the collector"
    assert summary["stop_reason"] and expected in summary["stop_reason"], summary["stop_reason"]
    assert expected in stderr
    state, _ = ck.load_checkpoint(run_dir)
    assert state["counters"]["frames"] == summary["counters"]["frames"] > 0


def test_resume_accepts_the_original_group_selections_and_names_a_changed_one(tmp_path):
    from velcro_rl.train import Trainer, schema_config

    cfg = schema_config({"env_factory": FAKE, "env": {"name": "case2", "obs": "no_force", "tau": 2,
                                                      "norm_steps": 10, "task_kwargs": {"time_limit": 10}},
                         "tau": 2, "agent": {"qnet": {"use_tactile": False, "mlp_hidden": [16, 16],
                                                      "lstm_hidden": 8, "tactile_lstm_hidden": 8,
                                                      "tactile_hidden": 16, "feature_dim": 8}},
                         "replay": {"batch_size": 4},
                         "train": {"total_frames": 20, "frames_per_batch": 10, "learning_starts": 10,
                                   "updates_per_batch": 1, "progress": False},
                         "eval": {"every_frames": 0, "episodes": 0}, "logger": {"backend": "none"}})
    groups = {"env": "case2", "agent": "multistep", "obs": "no_force", "logger": "none", "experiment": "smoke"}
    a = Trainer(cfg, run_dir=tmp_path, groups=groups)
    a.run()
    a.close()
    same = ["experiment=smoke", "env=case2", "obs=no_force", "agent=multistep", "logger=none", "tau=2",
            f"resume={tmp_path}", "train.total_frames=30"]
    b = Trainer({"resume": str(tmp_path)}, overrides=same)
    assert b.cfg.train.total_frames == 30 and b.groups["experiment"] == "smoke"
    for changed, name in (["experiment=paper"], "experiment"), (["obs=full"], "obs"), (["tau=8"], "tau"):
        with pytest.raises(ValueError, match=f"group '{name}'.*started with {name}=") as err:
            Trainer({"resume": str(tmp_path)}, overrides=[*changed, f"resume={tmp_path}"])
        assert changed[0] in str(err.value)


def test_truncated_checkpoint_is_named_and_the_previous_one_offered(tmp_path):
    import torch

    def replay(path):
        path.mkdir()
        (path / "data.bin").write_bytes(b"x" * 5000)

    old = ck.save_checkpoint(tmp_path, 1, {"v": torch.arange(1000)}, extras={"replay": replay})
    new = ck.save_checkpoint(tmp_path, 2, {"v": torch.arange(2000)}, extras={"replay": replay})
    state_file = new / ck.STATE_FILE
    blob = state_file.read_bytes()
    state_file.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ck.CheckpointError, match="truncated") as err:
        ck.load_checkpoint(tmp_path)
    assert str(state_file) in str(err.value) and str(old) in str(err.value) and "resume_fallback" in str(err.value)
    state, where = ck.load_checkpoint(tmp_path, fallback=True)
    assert where == old and state["v"].numel() == 1000

    state_file.write_bytes(blob)  # repaired; now cut the replay instead
    (new / "replay" / "data.bin").write_bytes(b"x" * 100)
    with pytest.raises(ck.CheckpointError, match=r"data\.bin.*truncated"):
        ck.load_checkpoint(tmp_path)


def test_resume_from_a_truncated_checkpoint_through_the_trainer(tmp_path):
    """The trainer passes ``resume_fallback`` on: refused by default, the older checkpoint on request."""
    from velcro_rl.train import Trainer
    from test_resume import _tiny_cfg

    cfg = _tiny_cfg(tmp_path, frames=20)
    cfg["checkpoint"] = {"every_frames": 10}
    a = Trainer(cfg, run_dir=tmp_path)
    a.run()
    a.close()
    newest = ck.latest_checkpoint(tmp_path)
    blob = (newest / ck.STATE_FILE).read_bytes()
    (newest / ck.STATE_FILE).write_bytes(blob[:100])
    with pytest.raises(ck.CheckpointError, match="truncated"):
        Trainer({"resume": str(tmp_path)})
    b = Trainer({"resume": str(tmp_path), "resume_fallback": True})
    assert b.resume_dir != newest and b.resume_state["counters"]["frames"] < 20


@pytest.mark.parametrize("where", ["loss", "gradient"])
def test_nonfinite_updates_are_skipped_and_never_reach_the_weights(tmp_path, monkeypatch, where):
    import torch

    from test_resume import _tiny_cfg
    from velcro_rl.train import Trainer

    cfg = _tiny_cfg(tmp_path, frames=40)
    cfg["train"]["skip_nonfinite"] = 3
    t = Trainer(cfg, run_dir=tmp_path)
    t.build()
    before = {k: v.clone() for k, v in t.loss_module.state_dict().items()}
    if where == "loss":
        original = t.loss_module.forward

        def poisoned(td):
            out = original(td)
            out.set("loss", out.get("loss") * float("nan"))
            return out

        monkeypatch.setattr(t.loss_module, "forward", poisoned)
    else:
        param = next(p for p in t.loss_module.parameters() if p.requires_grad)
        param.register_hook(lambda g: g * float("inf"))
    try:
        summary = t.run()
    finally:
        t.close()
    n = summary["counters"]
    assert n["skipped_updates"] == 3 and n["updates"] == 0
    assert summary["exit_status"] == 1 and "non-finite" in summary["stop_reason"]
    for key, value in t.loss_module.state_dict().items():
        assert torch.equal(value, before[key]), f"{key} changed"
    assert not t.optimizer.state_dict()["state"], "the optimiser accumulated state from a skipped update"


@pytest.mark.timeout(400)
def test_sigkill_and_resume_with_non_default_groups_on_the_real_simulator(tmp_path):
    """Real simulator, non-default groups: SIGKILL mid-run, then the same command line plus resume=
    continues from the last checkpoint with the run's own selections."""
    run_dir = tmp_path / "run"
    groups = ["env=case3", "agent=singlestep", "obs=no_position", "logger=csv"]
    small = ["train.progress=false", "train.frames_per_batch=10", "train.learning_starts=10",
             "train.updates_per_batch=1", "replay.batch_size=4", "eval.episodes=1", "eval.every_frames=1000",
             "checkpoint.every_frames=20", "checkpoint.every_minutes=null", "train.total_frames=100000",
             "train.max_minutes=null", "train.async_collection=false", "env.norm_steps=10",
             "+env.task_kwargs.max_actions=8"]
    cmd = [sys.executable, "-m", "velcro_rl.train", *groups, *small]
    proc = subprocess.Popen([*cmd, f"hydra.run.dir={run_dir}"], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while sum(e["event"] == "checkpoint" for e in read_events(run_dir)) < 2:
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < deadline, "no checkpoints in time"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    state, _ = ck.load_checkpoint(run_dir)
    assert state["groups"]["env"] == "case3" and state["groups"]["obs"] == "no_position"
    frames = state["counters"]["frames"]
    out = subprocess.run([*cmd, f"hydra.run.dir={tmp_path / 'again'}", f"resume={run_dir}",
                          f"train.total_frames={frames + 20}"],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    resume = [e for e in read_events(run_dir) if e["event"] == "resume"][-1]
    assert {k: resume[k] for k in ("frames", "episodes", "updates", "batches")} == {
        k: state["counters"][k] for k in ("frames", "episodes", "updates", "batches")}
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["counters"]["frames"] == frames + 20 and summary["exp_name"].startswith("singlestep-no_position")
    refused = subprocess.run([*cmd[:3], "env=case1", *groups[1:], *small, f"resume={run_dir}",
                              f"hydra.run.dir={tmp_path / 'refused'}"],
                             cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=240)
    assert refused.returncode != 0 and "started with env=case3" in refused.stderr + refused.stdout


class _DeadProcess:
    pid, exitcode = 4242, -9

    @staticmethod
    def is_alive() -> bool:
        return False


def test_torchrl_noticing_a_dead_worker_first_still_gives_the_watchdog_failure():
    """TorchRL's iterator raises its own RuntimeError when it sees a dead worker before the watcher's
    next poll (seen in benchmarks/clean_stop.py under load): the run must still get CollectorFailure,
    which it turns into a final checkpoint and exit 1, not a traceback."""
    from velcro_rl.utils.run_control import CollectorFailure, CollectorWatchdog

    watchdog = CollectorWatchdog(lambda: [_DeadProcess()], poll_s=3600.0)  # the watcher never polls
    with watchdog:
        with pytest.raises(CollectorFailure, match="exited with code -9"):
            with watchdog.waiting("waiting for a batch"):
                raise RuntimeError("At least one process failed: worker 0 (exit code -9).")
    alive = CollectorWatchdog(lambda: [], poll_s=3600.0)  # no dead worker: other errors pass through
    with alive:
        with pytest.raises(ZeroDivisionError):
            with alive.waiting("waiting for a batch"):
                raise ZeroDivisionError
