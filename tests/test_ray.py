"""collector=ray on the real simulator: a local Ray cluster, two remote workers, one training loop."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
# Imported, not importorskip'ed: scripts/run.sh installs the [ray] extra, so a broken Ray install fails the
# suite instead of silently skipping the README's Ray claims.
import ray  # noqa: E402,F401


def _raylets() -> int:
    out = subprocess.run(["pgrep", "-f", "raylet"], capture_output=True, text=True)
    return len(out.stdout.split())


@pytest.mark.timeout(900)
def test_ray_collector_trains_and_keeps_workers_episodes_apart(tmp_path):
    before = _raylets()
    run_dir = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline")
    proc = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", "experiment=smoke", "collector=ray", "collector.num_collectors=2",
         "logger=csv", "train.total_frames=200", "train.max_minutes=10", "checkpoint.every_frames=0",
         "train.progress=false", f"hydra.run.dir={run_dir}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=840)
    assert proc.returncode == 0, proc.stderr[-4000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["counters"]["frames"] >= 200 and summary["counters"]["updates"] > 0
    assert summary["last_eval"]["episodes"] == 2
    assert _raylets() <= before, "the run left its local Ray cluster running"

    # every stored episode is one worker's episode: one reset at its start, one worker index
    from velcro_rl.training.replay import EPISODE_KEY, ReplayConfig, SequenceReplay

    ckpt = sorted((run_dir / "checkpoints").glob("step_*"))[-1]
    rb = SequenceReplay(ReplayConfig(capacity=2000, slice_len=4, batch_size=16))
    rb.loads(ckpt / "replay")  # unfinished trajectories written out too
    data = rb.buffer[: len(rb)]
    valid = data["valid"].reshape(-1)
    episodes = data[EPISODE_KEY][valid]
    is_init = data["is_init"].reshape(-1)[valid]
    workers = data["worker_index"].reshape(-1)[valid]
    assert set(workers.tolist()) == {0, 1}, "both remote workers should have contributed episodes"
    for e in torch.unique(episodes):
        rows = episodes == e
        assert int(is_init[rows].sum()) <= 1 and torch.unique(workers[rows]).numel() == 1
    # trajectory ids are unique across workers (both count from 0 remotely), so no two workers'
    # unfinished episodes can ever be staged under one id
    traj = data["collector", "traj_ids"].reshape(-1)[valid]
    for tid in torch.unique(traj):
        assert torch.unique(workers[traj == tid]).numel() == 1, f"trajectory id {int(tid)} used by two workers"


@pytest.mark.timeout(600)
def test_ray_collector_joins_an_existing_cluster_by_address(tmp_path):
    """collector.ray_address: the run joins a cluster started with ``ray start`` and leaves it running."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_bin = str(Path(sys.executable).parent / "ray")
    env = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline")
    start = subprocess.run([ray_bin, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                            "--disable-usage-stats"], env=env, capture_output=True, text=True, timeout=180)
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        run_dir = tmp_path / "run"
        proc = subprocess.run(
            [sys.executable, "-m", "velcro_rl.train", "experiment=smoke", "collector=ray",
             f"collector.ray_address=127.0.0.1:{port}", "logger=csv", "train.total_frames=60",
             "checkpoint.every_frames=0", "train.progress=false", f"hydra.run.dir={run_dir}"],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=420)
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert json.loads((run_dir / "summary.json").read_text())["counters"]["frames"] >= 60
        status = subprocess.run([ray_bin, "status", f"--address=127.0.0.1:{port}"], env=env, capture_output=True,
                                text=True, timeout=120)
        assert status.returncode == 0, "the run stopped a cluster it did not start"
    finally:
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True, timeout=120)


def test_worker_index_transform_marks_every_entry():
    from torchrl.envs import GymEnv, TransformedEnv

    from velcro_rl.envs.transforms import WorkerIndex

    env = TransformedEnv(GymEnv("CartPole-v1"), WorkerIndex(3))
    data = env.rollout(5)
    assert (data["worker_index"] == 3).all() and (data["next", "worker_index"] == 3).all()
    assert env.observation_spec["worker_index"].shape == (1,)


@pytest.mark.timeout(600)
def test_the_learners_weights_and_epsilon_reach_the_remote_workers(tmp_path):
    """The trainer's Ray collector (real simulator, two remote workers): after the learner makes its
    Q-network prefer one action and sets epsilon to 0, every decision the workers then collect is that
    action; with epsilon 1, the workers explore again. Both go through ``update_policy_weights_``."""
    from velcro_rl.train import Trainer

    cfg = {"env": {"name": "case2", "tau": 1, "obs": "no_force", "norm_steps": 10, "task_kwargs": {"max_actions": 12}},
           "tau": 1, "agent": {"name": "reactive", "qnet": {"recurrent": False, "use_tactile": False,
                                                            "mlp_hidden": [8]}},
           "collector": {"backend": "ray", "num_collectors": 2}, "train": {"frames_per_batch": 20, "progress": False},
           "eval": {"every_frames": 0, "episodes": 1}, "checkpoint": {"every_frames": 0}, "logger": {"backend": "none"}}
    trainer = Trainer(cfg, run_dir=tmp_path)
    trainer.build()
    try:
        head = [m for m in trainer.qnet.modules() if isinstance(m, torch.nn.Linear) and m.out_features == 6][-1]
        greedy = trainer.explore_policy[-1]

        def actions_after_update() -> torch.Tensor:
            trainer.collector.update_policy_weights_()
            batches = []
            for batch in trainer.collector:  # batches in flight may predate the update: skip two
                batches.append(batch)
                if len(batches) == 3:
                    break
            return batches[-1]["action"].reshape(-1, 6).argmax(-1)

        with torch.no_grad():
            head.weight.zero_()
            head.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 10.0, 0.0, 0.0]))  # the network wants action 3
            greedy.eps.fill_(0.0)
        assert set(actions_after_update().tolist()) == {3}
        with torch.no_grad():
            greedy.eps.fill_(1.0)
        assert len(set(actions_after_update().tolist())) >= 3  # random again: the new epsilon arrived
    finally:
        trainer.close()
