"""Demonstrations (``velcro_rl.training.demonstrations``, ``demo.*``): recording, the margin loss, training with them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from velcro_rl.envs import spec as S
from velcro_rl.envs.torchrl_env import EnvConfig, make_env
from velcro_rl.modules import build_q_network
from velcro_rl.modules.config import QNetConfig
from velcro_rl.objectives import make_loss
from velcro_rl.objectives.sequence_dqn import EXPERT
from velcro_rl.training.demonstrations import (
    DemoConfig,
    PrivilegedScriptPolicy,
    collect_demonstrations,
)

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def _fake_env(factory, obs="full", seed=0, privileged=True, time_limit=12):
    q = build_q_network(QNetConfig(use_tactile=obs != "no_force"))
    cfg = EnvConfig(name="fake", seed=seed, tau=2, obs=obs, norm_steps=10)
    env = make_env(cfg, policy_primers=[q.make_primer()],
                   dm_env_factory=factory(time_limit=time_limit, privileged=privileged))
    return env, q


class _AlwaysUp:
    """A scripted policy that records the raw observations it was given."""

    def __init__(self):
        self.seen, self.resets = [], 0

    def reset(self):
        self.resets += 1

    def __call__(self, timestep):
        self.seen.append(timestep)
        return 4  # +z


def test_recorded_episodes_are_padded_whole_episodes(fake_velcro_factory):
    """Each demonstration row starts at its reset, is marked expert and valid exactly on its real
    decisions, and is zero after them; the no-force ablation records no tactile entries."""
    env, _ = _fake_env(fake_velcro_factory)
    demos = collect_demonstrations(env, 3, successful_only=False)
    td = demos.episodes
    assert td.shape[0] == 3 and demos.attempts == 3 and int(demos.lengths.max()) == td.shape[1]
    for i, n in enumerate(demos.lengths.tolist()):
        assert bool(td["is_init"][i, 0]) and not bool(td["is_init"][i, 1:n].any())
        assert td["valid"][i, :n].all() and not td["valid"][i, n:].any()
        assert td[EXPERT][i, :n].all() and not td[EXPERT][i, n:].any()
        assert bool(td["next", "done"][i, n - 1]) and not bool(td["next", "done"][i, : n - 1].any())
        assert (td["action"][i, :n].sum(-1) == 1).all()
    env_nf, _ = _fake_env(fake_velcro_factory, obs="no_force")
    nf = collect_demonstrations(env_nf, 1, successful_only=False)
    assert S.TACTILE not in nf.episodes.keys() and S.POSITION in nf.episodes.keys()


def test_the_script_reads_the_raw_privileged_observation(fake_velcro_factory):
    """The demonstrator sees the simulator's own observation (unnormalised position, the boundary),
    not the agent's normalised entries, and is reset at every episode's start."""
    env, _ = _fake_env(fake_velcro_factory)
    script = _AlwaysUp()
    td = env.rollout(5, PrivilegedScriptPolicy(env, script), break_when_any_done=True)
    assert script.resets == 1 and script.seen[0].first() and not script.seen[1].first()
    raw = torch.as_tensor(script.seen[0].observation[S.POSITION], dtype=torch.float32)
    assert not torch.allclose(raw, td["position"][0], atol=1e-3)  # the env's entry is normalised
    assert all(k in script.seen[0].observation for k in S.PRIVILEGED_KEYS)
    assert (td["action"].argmax(-1) == 4).all()


def test_unpeeled_demonstrations_are_refused_when_only_successes_count(fake_velcro_factory):
    env, _ = _fake_env(fake_velcro_factory, time_limit=3)  # too short for anything to peel
    with pytest.raises(RuntimeError, match="peeled only 0"):
        collect_demonstrations(env, 2, successful_only=True, max_attempts=3)


def test_margin_loss_teaches_the_demonstrators_actions(fake_velcro_factory):
    """Updates on demonstrations alone raise the greedy agreement with the demonstrator to (nearly) all
    decisions, and the margin loss is zero once every expert action leads by the margin."""
    env, q = _fake_env(fake_velcro_factory)
    demos = collect_demonstrations(env, 4, successful_only=False)
    # a demonstrator that does not always do the same thing: replace the actions by a fixed pattern
    td = demos.episodes
    pattern = torch.arange(td.shape[1]) % 3
    td.set("action", torch.nn.functional.one_hot(pattern, S.NUM_ACTIONS).expand(td.shape[0], -1, -1).clone())
    loss, _ = make_loss(q, expert_margin=1.0, expert_weight=10.0)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    from torchrl.modules import set_recurrent_mode

    def step():
        with set_recurrent_mode(True):
            out = loss(td.clone())
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        return out

    first = step()
    for _ in range(150):
        last = step()
    assert float(first["expert_agreement"]) < 0.6
    assert float(last["expert_agreement"]) > 0.95
    assert float(last["margin_loss"]) < 0.2 * float(first["margin_loss"])


def test_rows_without_the_expert_key_are_unaffected(fake_velcro_factory):
    env, q = _fake_env(fake_velcro_factory)
    demos = collect_demonstrations(env, 2, successful_only=False)
    loss, _ = make_loss(q, expert_margin=1.0, expert_weight=1.0)
    from torchrl.modules import set_recurrent_mode

    with set_recurrent_mode(True):
        with_key = loss(demos.episodes.clone())
        without = loss(demos.episodes.exclude(EXPERT))
    assert "margin_loss" in with_key.keys() and "margin_loss" not in without.keys()
    assert float(with_key["loss"]) == pytest.approx(float(without["loss"]) + float(with_key["margin_loss"]), rel=1e-5)


def test_demo_config_is_validated():
    with pytest.raises(ValueError, match="demonstrator"):
        DemoConfig(episodes=2, demonstrator="geom_gredy")
    with pytest.raises(ValueError, match="rows_per_update"):
        DemoConfig(episodes=2, rows_per_update=0)
    with pytest.raises(ValueError, match="margin"):
        DemoConfig(margin=-1.0)


def test_training_with_demonstrations_on_the_real_simulator(tmp_path):
    """demo.* on a tiny real run: the demonstrations are recorded (GeomGreedy on the real simulator),
    the pre-training updates run and count, the demonstration metrics are logged, and a resumed run
    records the same demonstrations again."""
    import json

    from tiny_training import TINY_REAL

    from velcro_rl.train import train

    overrides = [*TINY_REAL, "logger=csv", "demo.episodes=2", "demo.successful_only=false", "demo.pretrain_updates=3",
                 "train.async_collection=false"]
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=overrides)
    summary = train(cfg, run_dir=tmp_path)
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    recorded = [e for e in events if e["event"] == "demonstrations"]
    assert len(recorded) == 1 and recorded[0]["episodes"] == 2 and recorded[0]["decisions"] > 2
    assert [e["updates"] for e in events if e["event"] == "pretrain"] == [3]
    assert summary["counters"]["updates"] >= 3 + 1
    logged = {str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.csv")}  # one file per metric
    assert any("train/demo_agreement" in p for p in logged) and any("pretrain/demo_agreement" in p for p in logged)

    from velcro_rl.train import Trainer

    resumed = Trainer({"resume": str(tmp_path)}, overrides=[f"resume={tmp_path}", "train.total_frames=30"])
    try:
        resumed.run()
    finally:
        resumed.close()
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    recorded = [e for e in events if e["event"] == "demonstrations"]
    assert len(recorded) == 2 and recorded[1]["decisions"] == recorded[0]["decisions"]
    assert [e["updates"] for e in events if e["event"] == "pretrain"] == [3]  # not repeated on resume


def test_repeat_aware_geom_greedy_ends_each_move_where_the_repeat_stops():
    """``GeomGreedy(repeat=k).decision_ends``: a move that stays inside the sphere of the flap's
    length around the boundary (a slack flap: the pull stays weak) runs on for up to ``k``
    primitives; the first step that leaves it ends the decision. ``repeat=1`` is one step."""
    from velcro_rl.baselines.scripted import GeomGreedy

    gripper, boundary = np.array([-0.05, 0.0, 0.05]), np.zeros(3)
    policy = GeomGreedy(repeat=8, step=0.015)
    policy._flap_length = 0.1  # slack: the gripper is 0.071 m from B
    ends = policy.decision_ends(gripper, boundary)
    up = S.ACTION_DIRECTIONS.index((0, 0, 1))
    # +z: |(-0.05, 0, 0.05 + 0.015 k)| first reaches 0.1 at k = 3 (0.0976 at k = 2, 0.1077 at k = 3)
    np.testing.assert_allclose(ends[up], gripper + [0, 0, 0.045])
    # -z stays inside the sphere, then below it, for all 8 steps
    down = S.ACTION_DIRECTIONS.index((0, 0, -1))
    np.testing.assert_allclose(ends[down], gripper + [0, 0, -0.12])
    one = GeomGreedy(repeat=1, step=0.015).decision_ends(gripper, boundary)
    np.testing.assert_allclose(one, gripper + 0.015 * np.asarray(S.ACTION_DIRECTIONS, float))
    with pytest.raises(ValueError, match="repeat"):
        GeomGreedy(repeat=0)
    with pytest.raises(ValueError, match="demonstrator"):
        DemoConfig(demonstrator="geomgreedy")


def test_repeat_aware_geom_greedy_peels_where_one_step_moves_time_out():
    """Real simulator, the agent's tau-8 macro-action env, case-2 test geometry 5: judged by one
    primitive, GeomGreedy's repeated moves ran past its target and it swung back and forth until
    the time limit (measured 2026-12-21); judged by where the repeat ends, it peels the strip."""
    from velcro_rl.baselines.scripted import GeomGreedy
    from velcro_rl.envs import load, test_set
    from velcro_rl.training.demonstrations import make_demonstrator

    geometry = test_set(2)[5]
    env = make_env(EnvConfig(name="case2", tau=8, normalize=False, task_kwargs={"privileged": True}),
                   dm_env_factory=lambda seed: load(geometry, privileged=True))
    try:
        script = make_demonstrator("geom_greedy", tau=8)
        assert isinstance(script, GeomGreedy) and script.repeat == 8
        td = env.rollout(10_000, PrivilegedScriptPolicy(env, script), break_when_any_done=True)
    finally:
        env.close()
    assert bool(td.get(("next", "status"))[-1, S.STATUS_SUCCESS] > 0.5)


def test_recording_plans_for_the_envs_own_repeat_limit(fake_velcro_factory, monkeypatch):
    """``collect_demonstrations`` reads tau from the env's macro-action transform, so a caller
    cannot record with a demonstrator planning for another repeat limit."""
    import velcro_rl.training.demonstrations as demonstrations

    seen = []
    original = demonstrations.make_demonstrator
    monkeypatch.setattr(demonstrations, "make_demonstrator", lambda name, tau=1: seen.append(tau) or original(name, tau))
    env, _ = _fake_env(fake_velcro_factory)  # tau 2
    collect_demonstrations(env, 1, successful_only=False)
    assert seen == [2]
