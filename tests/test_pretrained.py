"""``velcro_rl.pretrained``: an agent exported from a run loads as a ready policy that acts as the
evaluation app's checkpoint does, on the real simulator."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_resume import _tiny_cfg  # noqa: E402

from velcro_rl import pretrained  # noqa: E402
from velcro_rl.envs import test_set  # noqa: E402
from velcro_rl.evaluation.runner import evaluate_checkpoint  # noqa: E402
from velcro_rl.training.trainer import Trainer  # noqa: E402
from velcro_rl.utils.checkpoint import CheckpointError, load_checkpoint  # noqa: E402


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A tiny real-simulator run (multi-step agent, 20 decisions, one update)."""
    run_dir = tmp_path_factory.mktemp("run")
    cfg = _tiny_cfg(run_dir, frames=20)
    cfg.pop("env_factory")
    cfg["env"] = {"name": "case2", "tau": 2, "norm_steps": 10}
    cfg["train"].update({"learning_starts": 10, "updates_per_batch": 1})
    trainer = Trainer(cfg, run_dir=run_dir)
    try:
        trainer.run()
    finally:
        trainer.close()
    return run_dir


def test_export_keeps_the_agent_and_drops_what_only_training_needs(trained_run, tmp_path):
    path = pretrained.export(trained_run, tmp_path / "agent")
    state, _ = load_checkpoint(tmp_path / "agent")
    assert set(state) <= set(pretrained.AGENT_KEYS) and {"qnet", "config", "norm_state"} <= set(state)
    assert not (path / "replay").exists() and "optimizer" not in state and "loss" not in state
    full = sum(f.stat().st_size for f in (trained_run / "checkpoints").rglob("*") if f.is_file())
    assert sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) < full / 2


def test_a_loaded_agent_plays_the_episodes_the_evaluation_app_plays(trained_run, tmp_path):
    pretrained.export(trained_run, tmp_path / "agent")
    agent = pretrained.load(tmp_path / "agent")
    assert agent.info["agent"] == "multistep" and agent.info["tau"] == 2 and not agent.qnet.training
    geometries = test_set(2)[:2]
    mine = agent.evaluate(geometries)
    app, _ = evaluate_checkpoint(tmp_path / "agent", geometries)
    assert [r.to_dict() for r in mine] == [r.to_dict() for r in app]
    env = agent.make_env(geometries[:1])
    try:
        td = env.rollout(3, agent.policy, break_when_any_done=True, auto_reset=True)
    finally:
        env.close()
    assert td.get("action").shape[-1] == 6 and td.numel() >= 1


def test_bad_agents_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no agent 'nope'"):
        pretrained.load("nope")
    (tmp_path / "broken" / "checkpoints").mkdir(parents=True)
    with pytest.raises(CheckpointError):
        pretrained.load(tmp_path / "broken")


def test_the_best_validated_policy_of_a_real_run_exports_too(trained_run, tmp_path):
    """KeepBest on the real simulator: the run's final validation is its best so far, kept in
    <run>/best, and that folder exports to an agent like the run itself."""
    from velcro_rl.training.callbacks import KeepBest

    best, _ = load_checkpoint(KeepBest.folder(trained_run))
    last, _ = load_checkpoint(trained_run)
    assert best["counters"]["frames"] == last["last_eval"]["frames"] == 20
    assert tuple(best["best_score"]) == (last["last_eval"]["eta"], last["last_eval"]["G"])
    agent = pretrained.load(pretrained.export(KeepBest.folder(trained_run), tmp_path / "best_agent"))
    assert agent.info["counters"]["frames"] == 20
