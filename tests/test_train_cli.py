"""Training iterations for every config value, and the train / evaluate command lines end to end.

The fast tests run on the fake velcro environment (``tests/fake_velcro.py``) through the apps'
``env_factory`` override; the same command lines run the real simulator without it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import velcro_rl.training.config  # noqa: F401
from velcro_rl.training.logger import read_csv_scalars

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
FAKE = "app_fakes:fake_load"
TINY = [
    f"env_factory={FAKE}",
    "+env.task_kwargs.time_limit=8",  # episodes end inside a batch, so the replay can sample
    "env.norm_steps=10",
    "train.total_frames=20",
    "train.frames_per_batch=10",
    "train.learning_starts=10",
    "train.updates_per_batch=1",
    "train.progress=false",
    "replay.batch_size=4",
    "eval.every_frames=0",
    "eval.episodes=1",
    "checkpoint.every_frames=0",
    "train.async_collection=false",  # covered by test_async_collection_iteration; spawning costs seconds
]
# One run per row; together the rows cover every value of every group.
COMBOS = [
    ("multistep", 1, "full", "case1", "csv"),
    ("multistep", 2, "no_force", "case2", "tensorboard"),
    ("multistep", 4, "no_position", "case3", "wandb"),
    ("multistep", 8, "full", "train", "none"),
    ("singlestep", 8, "no_position", "case1", "csv"),
    ("reactive", 8, "no_force", "train", "csv"),
]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), str(ROOT), env.get("PYTHONPATH", "")])
    env["WANDB_MODE"] = "offline"
    env["HYDRA_FULL_ERROR"] = "1"
    return env


@pytest.mark.parametrize("agent, tau, obs, env, logger", COMBOS)
def test_one_training_iteration(tmp_path, agent, tau, obs, env, logger):
    from velcro_rl.train import train

    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(
            "train",
            overrides=[f"agent={agent}", f"tau={tau}", f"obs={obs}", f"env={env}", f"logger={logger}", *TINY],
        )
    summary = train(cfg, run_dir=tmp_path)
    n = summary["counters"]
    assert n["frames"] == 20 and n["batches"] == 2
    assert n["updates"] >= 1, "no gradient step was taken"
    assert summary["last_eval"]["episodes"] == 1
    assert (tmp_path / "checkpoints" / "LATEST").is_file()
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "config.yaml").is_file()
    if logger == "csv":
        scalars = read_csv_scalars(tmp_path / "logs")
        assert scalars["train/loss"] and scalars["train/loss"][-1][0] == 20
        assert f"eval/{env}/eta" in scalars and "time/decisions_per_second" in scalars
    elif logger == "tensorboard":  # read the event file back
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        events = list((tmp_path / "logs").rglob("events.out.tfevents*"))
        assert events
        acc = EventAccumulator(str(events[0].parent))
        acc.Reload()
        assert [e.step for e in acc.Scalars("train/loss")][-1] == 20
        assert f"eval/{env}/eta" in acc.Tags()["scalars"]
    elif logger == "wandb":  # read the offline run back, without syncing it
        from velcro_rl.training.logger import read_wandb_offline

        run = read_wandb_offline(tmp_path)
        assert run["complete"], "train() returned before the W&B run file held its exit record"
        losses = [row for row in run["history"] if "train/loss" in row]
        # one row per logging call, on the dashboard's axes: decisions, episodes, training minutes
        assert losses and losses[-1]["time/decisions"] == 20, losses[-1:]
        assert {"time/episodes", "time/train_minutes"} <= set(losses[-1])
        evals = [row for row in run["history"] if f"eval/{env}/eta" in row]
        assert evals and evals[-1]["time/decisions"] == 20 and "eval/eta" not in run["summary"]
        assert run["summary"]["train/loss"] == losses[-1]["train/loss"]
        # every metric plotted against decisions (define_metric), tags from the config
        assert run["metrics"]["train/*"] == "time/decisions" and run["metrics"]["eval/*"] == "time/decisions"
        assert {f"agent:{agent}", f"obs:{obs}", f"env:{env}"} <= set(run["tags"])


@pytest.mark.parametrize("workers", [1, 2])
def test_async_collection_iteration(tmp_path, workers):
    from velcro_rl.train import train

    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=["logger=none", *TINY, "train.async_collection=true",
                                          f"collector.num_collectors={workers}"])
    summary = train(cfg, run_dir=tmp_path)
    assert summary["counters"]["frames"] == 20 and summary["counters"]["updates"] >= 1
    assert summary["last_eval"]["episodes"] == 1
    pids = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [len(e["worker_pids"]) for e in pids if e["event"] == "collector"] == [workers]


def _run(args, timeout=120, cwd=ROOT):
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout
    )
    elapsed = time.monotonic() - t0
    assert proc.returncode == 0, f"{args}\nSTDOUT:\n{proc.stdout[-3000:]}\nSTDERR:\n{proc.stderr[-5000:]}"
    return proc, elapsed


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("smoke")
    proc, elapsed = _run(
        [
            "-m", "velcro_rl.train", "experiment=smoke", "logger=csv", f"env_factory={FAKE}",
            "+env.task_kwargs.time_limit=30", f"hydra.run.dir={run_dir}",
        ]
    )
    return run_dir, proc, elapsed


def test_smoke_cli(smoke_run):
    run_dir, proc, elapsed = smoke_run
    # ~10-30 s here; the bound leaves room for a loaded shared machine
    assert elapsed < 120, f"smoke run took {elapsed:.1f}s"
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    assert last["frames"] == 200 and last["val_eta"] is not None
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["counters"]["frames"] == 200
    assert summary["last_eval"]["episodes"] == 2
    assert (run_dir / ".hydra" / "config.yaml").is_file()
    scalars = read_csv_scalars(run_dir / "logs")
    steps = [s for s, _ in scalars["train/epsilon"]]
    assert steps == list(range(20, 201, 20))
    assert [s for s, _ in scalars["eval/train/eta"]] == [200]  # the default env: train
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert [e["frames"] for e in events if e["event"] == "checkpoint"] == [100, 200]


def test_evaluate_cli_checkpoint(smoke_run, tmp_path):
    from velcro_rl.evaluate import evaluate_checkpoint, test_geometries

    run_dir, _, _ = smoke_run
    out = tmp_path / "w2.json"
    proc, _ = _run(["-m", "velcro_rl.evaluate", f"checkpoint={run_dir}", "case=1", "episodes=4", "workers=2",
                    "progress=false", f"output={out}", f"hydra.run.dir={tmp_path}"])
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    assert last["episodes"] == 4 and last["output"] == str(out)
    report = json.loads(out.read_text())
    assert set(report["summary"]) >= {"eta", "t_f", "G", "peeled_hist"}
    ep = report["episodes"][0]
    assert set(ep) >= {"geometry", "success", "lost_hold", "finish_time", "episode_return", "peeled"}
    assert ep["geometry"]["kind"] in ("flat", "cylinder", "cuboid")
    assert [e["index"] for e in report["episodes"]] == [0, 1, 2, 3]
    # greedy and deterministic: one in-process worker reproduces the two-worker CLI run exactly
    serial, _ = evaluate_checkpoint(run_dir, test_geometries(1, 4), workers=1)
    assert [r.to_dict() for r in serial] == report["episodes"], "results depend on the number of workers"


def test_evaluate_cli_baseline(tmp_path):
    from velcro_rl.baselines import OpenLoop  # noqa: F401 - an import error fails, never skips
    out = tmp_path / "open_loop.json"
    _run(["-m", "velcro_rl.evaluate", "agent=open_loop", "case=1", "episodes=3", f"env_factory={FAKE}",
          "+env.task_kwargs.time_limit=30", f"output={out}", "progress=false", f"hydra.run.dir={tmp_path}"])
    report = json.loads(out.read_text())
    assert report["agent"] == "open_loop" and report["summary"]["episodes"] == 3
    assert report["task_kwargs"] == {"time_limit": 30}  # the report records what it measured


def test_train_cli_rejects_bad_key(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", "optim.lrr=1", f"hydra.run.dir={tmp_path}"],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode != 0 and "optim.lrr" in proc.stderr


@pytest.mark.timeout(180)
def test_smoke_cli_real_simulator(tmp_path):
    """experiment=smoke on the real simulator (tiny overrides), then its checkpoint on test case 1."""
    run_dir = tmp_path / "run"
    _, elapsed = _run(["-m", "velcro_rl.train", "experiment=smoke", "logger=csv", "train.total_frames=40",
                       "eval.episodes=1", "checkpoint.every_frames=0", "train.progress=false",
                       f"hydra.run.dir={run_dir}"], timeout=170)
    assert elapsed < 120, f"real-simulator smoke run took {elapsed:.1f}s"  # ~30-50 s here
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["counters"]["frames"] == 40 and summary["last_eval"]["episodes"] == 1
    assert 40 <= summary["counters"]["primitive_steps"] <= 40 * 8  # 1..tau primitives per decision
    logged = read_csv_scalars(run_dir / "logs")["train/primitive_steps"]
    assert logged[-1] == (40, float(summary["counters"]["primitive_steps"]))
    out = tmp_path / "case1.json"
    _run(["-m", "velcro_rl.evaluate", f"checkpoint={run_dir}", "case=1", "episodes=2", "workers=2",
          "progress=false", f"output={out}", f"hydra.run.dir={tmp_path}"], timeout=170)
    report = json.loads(out.read_text())
    assert report["summary"]["episodes"] == 2 and report["episodes"][0]["geometry"]["kind"] == "flat"
    # the real simulator is deterministic: one in-process worker reproduces the two-worker run exactly
    from velcro_rl.evaluate import evaluate_checkpoint, test_geometries

    serial, _ = evaluate_checkpoint(run_dir, test_geometries(1, 2), workers=1)
    assert [r.to_dict() for r in serial] == report["episodes"], "results depend on the number of workers"


@pytest.mark.parametrize("agent, tau, obs, env, logger", COMBOS)
def test_one_training_iteration_real_simulator(tmp_path, agent, tau, obs, env, logger):
    """Every env / agent / obs / tau value builds and takes a gradient step on the real simulator."""
    from velcro_rl.train import train

    real = [o for o in TINY if not o.startswith(("env_factory=", "+env.task_kwargs.time_limit"))]
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=[f"agent={agent}", f"tau={tau}", f"obs={obs}", f"env={env}",
                                          "logger=none", *real, "+env.task_kwargs.max_actions=6"])
    summary = train(cfg, run_dir=tmp_path)
    n = summary["counters"]
    assert n["frames"] == 20 and n["updates"] >= 1 and n["episodes"] >= 2
    assert summary["last_eval"]["episodes"] == 1


def test_boundary_auxiliary_trains_on_the_real_simulator(tmp_path):
    """loss.aux_boundary_weight > 0: the training env reports the boundary and the auxiliary loss is logged."""
    import math

    from velcro_rl.train import train

    real = [o for o in TINY if not o.startswith(("env_factory=", "+env.task_kwargs.time_limit"))]
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=["env=case2", "logger=csv", *real, "+env.task_kwargs.max_actions=6",
                                          "loss.aux_boundary_weight=1.0"])
    summary = train(cfg, run_dir=tmp_path)
    assert summary["counters"]["updates"] >= 1
    logged = read_csv_scalars(tmp_path / "logs")
    aux = logged["train/aux_loss"]
    assert aux and all(math.isfinite(v) and v > 0 for _, v in aux)
    assert all(0 <= v <= 180 for _, v in logged["train/aux_direction_deg"])
