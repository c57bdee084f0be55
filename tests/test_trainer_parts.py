"""The trainer's parts as public units: batch ingestion, the learner's update, the callbacks' hooks.

Each runs on the fake velcro environment (``tests/app_fakes.py``) through a real :class:`Trainer`
build, and is called through its public name, as benchmarks and other projects call it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_resume import _tiny_cfg  # noqa: E402

from velcro_rl.training.callbacks import Callback, PeriodicCheckpoint, PeriodicValidation  # noqa: E402
from velcro_rl.training.ingest import POLICY_INTERMEDIATES  # noqa: E402
from velcro_rl.training.logger import read_events  # noqa: E402
from velcro_rl.training.replay import VALID  # noqa: E402
from velcro_rl.training.trainer import Trainer  # noqa: E402


@pytest.fixture
def built(tmp_path):
    trainer = Trainer(_tiny_cfg(tmp_path, frames=40), run_dir=tmp_path)
    trainer.build()
    yield trainer
    trainer.close()


def test_ingest_stores_a_batch_counts_it_and_offsets_its_trajectories(built):
    batches = iter(built.collector)
    batch = next(batches)
    assert any(k in batch.keys() for k in POLICY_INTERMEDIATES), "the policy's intermediates reach the batch"
    built.counters["traj_offset"] = 1000  # as after a resume
    raw_ids = batch.get(("collector", "traj_ids")).clone()
    metrics = built.ingestor.ingest(batch)
    n = batch.numel()
    assert built.counters["frames"] == n
    built.replay.flush()  # unfinished episodes wait in the staging area: write them out to look at them
    stored = built.replay.buffer.storage[: len(built.replay)]
    real = stored.get(VALID).reshape(-1)
    assert int(real.sum()) == n, "every collected decision is stored once (besides padding)"
    assert not any(k in stored.keys() for k in POLICY_INTERMEDIATES), "intermediates were stored"
    ids = stored.get(("collector", "traj_ids"))[real]
    assert sorted(ids.tolist()) == sorted((raw_ids.reshape(-1) + 1000).tolist())
    assert built.counters["max_traj_id"] == int(raw_ids.max()) + 1000
    done = int(batch.get(("next", "done")).sum())
    assert built.counters["episodes"] == done
    assert 0.0 <= metrics["train/epsilon"] <= 1.0
    assert ("train/episode_success" in metrics) == (done > 0)


def test_learner_update_steps_the_optimiser_and_counts(built):
    batches = iter(built.collector)
    while len(built.replay) < built.cfg.train.learning_starts:
        built.ingestor.ingest(next(batches))
    before = [p.detach().clone() for p in built.qnet.parameters()]
    metrics = built.learner.update(3)
    assert built.counters["updates"] == 3 and built.counters["skipped_updates"] == 0
    assert {"train/loss", "train/td_error", "train/q_value", "train/grad_norm"} <= set(metrics)
    assert any(not torch.equal(a, b) for a, b in zip(before, built.qnet.parameters())), "no weight moved"
    assert built.learner.stop_reason is None


class Recorder(Callback):
    """Records the hooks in the order the loop calls them."""

    def __init__(self):
        self.calls = []

    def on_train_start(self, trainer):
        self.calls.append("start")

    def on_batch_logged(self, trainer, metrics):
        self.calls.append(("batch", trainer.counters["frames"], "train/epsilon" in metrics))

    def on_step_end(self, trainer):
        self.calls.append("step_end")

    def on_before_next_batch(self, trainer):
        self.calls.append("next")

    def on_train_end(self, trainer, interrupted):
        self.calls.append(("end", interrupted))


def test_callbacks_are_called_in_the_loop_order(tmp_path):
    recorder = Recorder()
    cfg = _tiny_cfg(tmp_path, frames=30)
    cfg["checkpoint"] = {"every_frames": 10, "every_minutes": None, "keep": 10}
    cfg["eval"] = {"every_frames": 20, "episodes": 1, "at_end": True}
    trainer = Trainer(cfg, run_dir=tmp_path, callbacks=[PeriodicValidation(), PeriodicCheckpoint(), recorder])
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    per_batch = ["step_end", "next"]
    assert recorder.calls == ["start", ("batch", 10, True), *per_batch, ("batch", 20, True), *per_batch,
                              ("batch", 30, True), "step_end", ("end", False)]
    events = [e["event"] for e in read_events(tmp_path)]
    # checkpoints at 10 and 20 (periodic) and 30 (final); validation at 20 (periodic) and 30 (at the end)
    assert events.count("checkpoint") == 3 and events.count("eval") == 2, events
    assert summary["last_eval"]["frames"] == 30


def test_without_callbacks_the_run_neither_validates_nor_checkpoints_midway(tmp_path):
    cfg = _tiny_cfg(tmp_path, frames=30)
    cfg["checkpoint"] = {"every_frames": 10, "every_minutes": None, "keep": 10}
    cfg["eval"] = {"every_frames": 10, "episodes": 1}
    trainer = Trainer(cfg, run_dir=tmp_path, callbacks=[])
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    assert summary["last_eval"] is None and summary["counters"]["frames"] == 30
    assert len(list((tmp_path / "checkpoints").glob("step_*"))) == 1  # the final one only


def test_keep_best_holds_the_best_validated_policy_beside_the_last(tmp_path):
    from velcro_rl.training.callbacks import KeepBest, default_callbacks
    from velcro_rl.utils.checkpoint import latest_checkpoint, load_checkpoint

    cfg = _tiny_cfg(tmp_path, frames=60)
    cfg["eval"] = {"every_frames": 10, "episodes": 2, "at_end": True}
    trainer = Trainer(cfg, run_dir=tmp_path)
    assert any(isinstance(c, KeepBest) for c in trainer.callbacks), "on by default (checkpoint.keep_best)"
    try:
        trainer.run()
    finally:
        trainer.close()
    evals = [e for e in read_events(tmp_path) if e["event"] == "eval"]
    assert len(evals) >= 5
    best_score = max((e["eta"], e["G"]) for e in evals)
    first_best = next(e["frames"] for e in evals if (e["eta"], e["G"]) == best_score)
    best = latest_checkpoint(KeepBest.folder(tmp_path))
    state, _ = load_checkpoint(best)
    assert state["counters"]["frames"] == first_best and tuple(state["best_score"]) == best_score
    assert len(list(best.parent.glob("step_*"))) == 1
    assert not (best / "replay").exists(), "the best checkpoint carries no replay"
    # a resumed run starts from the saved best score: a worse validation does not replace it
    resumed = Trainer({"resume": str(tmp_path)}, overrides=["resume=x", "train.total_frames=60"])
    keeper = next(c for c in resumed.callbacks if isinstance(c, KeepBest))
    resumed.build()
    try:
        keeper.on_train_start(resumed)
    finally:
        resumed.close()
    assert keeper.best == best_score
    assert not any(isinstance(c, KeepBest) for c in default_callbacks(
        Trainer({**cfg, "checkpoint": {"keep_best": False}}, run_dir=tmp_path / "other").cfg))
