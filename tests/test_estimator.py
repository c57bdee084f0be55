"""Tactile-greedy: the boundary dataset, the estimator's fit, the policy and the app, on the real simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from velcro_rl.baselines.estimators import tactile_data as data_lib
from velcro_rl.baselines.estimators.tactile import BoundaryEstimator, FEATURES, load_estimator
from velcro_rl.baselines.tactile_greedy import TactileGreedy
from velcro_rl.baselines.train_estimator import EstimatorAppConfig, FitConfig, fit_estimator
from velcro_rl.envs import Geometry, load, spec
from velcro_rl.envs.geometry import rotation_matrix

from python_runner import run_python



def test_dataset_labels_follow_the_true_geometry():
    """On a tilted flat strip the labelled normal is R e_z, the direction toward the attached part is
    R e_x (the strip runs along +x from the handle end) and the boundary lies on the surface, until
    the strip comes off."""
    euler = (0.2, -0.3, 0.7)
    env = load(Geometry("flat", euler=euler), seed=0, privileged=True, max_actions=25)
    row = data_lib.collect_episode(env, episode_seed=3, max_random=0.0)  # GeomGreedy only
    rot = rotation_matrix(euler)
    n = len(row["features"])
    assert row["features"].shape == (n, FEATURES) and 2 <= n <= 26
    np.testing.assert_allclose(row["normal"], np.tile(rot @ [0, 0, 1.0], (n, 1)), atol=1e-6)
    np.testing.assert_allclose(row["direction"], np.tile(rot @ [1.0, 0, 0], (n, 1)), atol=1e-6)
    grasps = row["features"][:, 180:183].astype(np.float64)  # the gripper's xyz (after the tactile block)
    points = grasps + row["offset_cm"] / 100.0
    heights = points @ (rot @ [0, 0, 1.0])  # distance of each boundary point along the plane's normal
    assert np.ptp(heights) < 0.005  # every boundary point on the one tilted plane
    along = points @ (rot @ [1.0, 0, 0])
    assert np.all(np.diff(along) >= -1e-6) and along[-1] > along[0]  # the boundary only advances
    assert row["features"][0, -spec.NUM_ACTIONS:].sum() == 0 and row["features"][1:, -spec.NUM_ACTIONS:].sum() == n - 1


@pytest.fixture(scope="module")
def small_dataset():
    return data_lib.collect_dataset(6, env="train", seed=5, max_random=0.5, workers=1, progress=False,
                                    task_kwargs={"max_actions": 30})


def test_dataset_layout_and_split(small_dataset, tmp_path):
    d = small_dataset
    assert d["format"] == data_lib.FORMAT and d["features"].shape[0] == 6 and d["features"].shape[2] == FEATURES
    assert all(int(d["mask"][i].sum()) == int(d["lengths"][i]) for i in range(6))
    assert len(d["geometries"]) == 6 and set(d["outcomes"]) <= {"SUCCESS", "LOST_HOLD", "DIVERGED", "TIME_LIMIT"}
    path = data_lib.save_dataset(d, tmp_path / "d.pt")
    again = data_lib.load_dataset(path)
    assert torch.equal(again["features"], d["features"])
    train, held_out = data_lib.split(d, 0.34, seed=0)
    assert train["features"].shape[0] == 4 and held_out["features"].shape[0] == 2
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="cannot be read"):
        data_lib.load_dataset(path)


def test_a_short_fit_lowers_the_loss(small_dataset):
    train, held_out = data_lib.split(small_dataset, 0.34, seed=0)
    model, info = fit_estimator(train, held_out, FitConfig(epochs=8, batch_size=2, lr=3e-3))
    losses = [h["train_loss"] for h in info["history"]]
    assert losses[-1] < 0.7 * losses[0], losses
    assert info["history"][-1]["held_out_position_cm_median"] > 0
    assert {h["lr"] for h in info["history"]} == {3e-3}  # tactile's default schedule: constant


def test_cosine_schedule_falls_from_the_rate_to_a_hundredth_and_is_the_fit_s(small_dataset):
    train, held_out = data_lib.split(small_dataset, 0.34, seed=0)
    _, info = fit_estimator(train, held_out, FitConfig(epochs=5, batch_size=2, lr=3e-3, lr_schedule="cosine"))
    rates = [h["lr"] for h in info["history"]]
    assert rates[0] == pytest.approx(3e-3) and rates[-1] == pytest.approx(3e-5)
    assert all(a > b for a, b in zip(rates, rates[1:])), rates
    assert rates[2] == pytest.approx(0.5 * (3e-3 + 3e-5))  # half way down the cosine
    typo = OmegaConf.merge(OmegaConf.structured(EstimatorAppConfig), {"fit": {"lr_schedule": "cosin"}})
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        OmegaConf.to_object(typo)


def test_tactile_greedy_acts_without_the_privileged_observations(tmp_path):
    model = BoundaryEstimator(hidden=16)
    path = model.save(tmp_path / "e.pt", metadata={"note": "untrained"})
    loaded, meta = load_estimator(path)
    assert meta == {"note": "untrained"}
    policy = TactileGreedy(loaded)
    env = load("case2", seed=0, max_actions=8)  # not privileged: the policy must not need the boundary
    ts = env.reset()
    steps = 0
    while not ts.last():
        assert not set(spec.PRIVILEGED_KEYS) & set(ts.observation)
        action = policy(ts)
        assert 0 <= action < spec.NUM_ACTIONS
        ts = env.step(action)
        steps += 1
    assert steps >= 1 and policy.last_estimate is not None
    assert abs(np.linalg.norm(policy.last_estimate[spec.BOUNDARY_NORMAL]) - 1.0) < 1e-5
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot be read"):
        load_estimator(tmp_path / "bad.pt")


@pytest.mark.timeout(500)
def test_app_trains_an_estimator_and_evaluate_runs_tactile_greedy_on_it(tmp_path):
    run_dir = tmp_path / "est"
    out = run_python(["-m", "velcro_rl.baselines.train_estimator", "kind=tactile", "data.episodes=4", "data.workers=2",
                "data.max_actions=20",
                "fit.epochs=2", "progress=false", f"hydra.run.dir={run_dir}"])
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["episodes"] == 4 and summary["held_out_episodes"] == 1
    assert summary["held_out_errors"]["position_cm_median"] > 0
    _, meta = load_estimator(run_dir / "estimator.pt")
    assert "train_estimator" in meta["command"] and meta["episodes"] == 4
    result = tmp_path / "tg.json"
    out = run_python(["-m", "velcro_rl.evaluate", "agent=tactile_greedy", f"checkpoint={run_dir / 'estimator.pt'}",
                "case=2", "episodes=1", "+env.task_kwargs.max_actions=10", "progress=false", f"output={result}",
                f"hydra.run.dir={tmp_path / 'eval'}"])
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(result.read_text())
    assert report["agent"] == "tactile_greedy" and report["estimator"].endswith("estimator.pt")
    assert report["summary"]["episodes"] == 1 and 1 <= report["episodes"][0]["finish_time"] <= 10


def test_evaluate_refuses_geom_greedy_with_a_checkpoint(tmp_path):
    out = run_python(["-m", "velcro_rl.evaluate", "agent=geom_greedy", f"checkpoint={tmp_path}", "case=1", "episodes=1",
                f"hydra.run.dir={tmp_path}"])
    assert out.returncode != 0 and "takes no checkpoint" in out.stderr


def test_the_shipped_estimator_loads_and_says_how_it_was_made():
    """pretrained/tactile_estimator.pt is what `evaluate agent=tactile_greedy` uses by default."""
    from velcro_rl.baselines.tactile_greedy import DEFAULT_ESTIMATOR

    model, meta = load_estimator(DEFAULT_ESTIMATOR)
    assert meta["kind"] == "tactile" and meta["episodes"] == 1000 and "train_estimator" in meta["command"]
    assert meta["held_out_errors"]["position_cm_median"] < 5.0  # the README's figure (2.8 cm)
    policy = TactileGreedy()  # the default file
    ts = load("case1", seed=0, max_actions=3).reset()
    assert 0 <= policy(ts) < spec.NUM_ACTIONS
