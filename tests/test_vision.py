"""Vision-greedy: the camera image, its dataset, the ResNet estimator's fit, the policy and the app."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

# Imported, not importorskip'ed: scripts/run.sh installs the [vision] extra, so a broken torchvision fails
# these tests instead of dropping them (tests/strict_skips.py fails CI on any skip anyway).
import torchvision  # noqa: E402,F401

from python_runner import run_python  # noqa: E402

from velcro_rl.baselines.estimators import vision_data  # noqa: E402
from velcro_rl.baselines.estimators.vision import VisionEstimator, load_vision_estimator  # noqa: E402
from velcro_rl.baselines.train_estimator import FitConfig, fit_vision_estimator  # noqa: E402
from velcro_rl.baselines.vision_greedy import VisionGreedy  # noqa: E402
from velcro_rl.envs import Geometry, load, spec  # noqa: E402
from velcro_rl.envs.geometry import rotation_matrix  # noqa: E402


def test_the_camera_sees_the_strip_but_not_which_hooks_hold():
    """The image shows the strip's shape only: marking every hook as let go without moving a node
    leaves the camera's image unchanged, while the video colours (attached blue, peeled orange) change."""
    env = load("case2", seed=1, camera_size=48)
    ts = env.reset()
    image = ts.observation[spec.RGBD]
    assert image.shape == (4, 48, 48) and image.dtype == np.float32
    assert 0.0 <= image[:3].min() and image[:3].max() <= 1.0 and 0.5 < image[3].min() and image[3].max() <= 4.0
    physics = env.physics
    video = physics.render(48, 48, camera_id=spec.CAMERA)
    held = physics.strip.attached.copy()
    physics.strip.attached[:] = False
    try:
        np.testing.assert_array_equal(physics.rgbd(48), image)
        assert np.abs(physics.render(48, 48, camera_id=spec.CAMERA).astype(int) - video).max() > 50
    finally:
        physics.strip.attached[:] = held
    with pytest.raises(ValueError, match="camera_size"):
        load("case1", camera_size=-1)


def test_image_dataset_labels_follow_the_true_geometry(tmp_path):
    euler = (0.2, -0.3, 0.7)
    env = load(Geometry("flat", euler=euler), seed=0, privileged=True, max_actions=12)
    row = vision_data.collect_image_episode(env, episode_seed=3, max_random=0.0, image_size=32, image_rate=1.0)
    rot = rotation_matrix(euler)
    n = len(row["move"])
    assert row["move"] == list(range(n)) and 2 <= n <= 12  # every frame but the episode's last one
    np.testing.assert_allclose(np.array(row["normal"]), np.tile(rot @ [0, 0, 1.0], (n, 1)), atol=1e-6)
    np.testing.assert_allclose(np.array(row["direction"]), np.tile(rot @ [1.0, 0, 0], (n, 1)), atol=1e-6)
    heights = np.array(row["point_cm"]) / 100.0 @ (rot @ [0, 0, 1.0])
    assert np.ptp(heights) < 0.005  # every boundary point on the tilted plane
    assert np.abs(row["rgb"][0].astype(int) - row["rgb"][-1]).max() > 0  # the gripper moved in view
    data = vision_data.pack_images([row, row], {"image_size": 32})
    assert data["rgb"].shape == (2 * n, 3, 32, 32) and data["depth"].dtype == torch.float16
    assert data["episode"].tolist() == [0] * n + [1] * n
    train, held_out = vision_data.split_images(data, 0.5, seed=0)
    assert train["rgb"].shape[0] == held_out["rgb"].shape[0] == n
    path = vision_data.save_image_dataset(data, tmp_path / "v.pt")
    assert torch.equal(vision_data.load_image_dataset(path)["rgb"], data["rgb"])
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="cannot be read"):
        vision_data.load_image_dataset(path)


def _tiny_dataset(n=24, size=32):
    """Dark frames with one bright square whose place is the boundary point; one fixed normal and
    direction: an image-to-boundary map a short fit can learn."""
    g = torch.Generator().manual_seed(0)
    rgb = torch.zeros(n, 3, size, size, dtype=torch.uint8)
    corner = torch.randint(0, size - 6, (n, 2), generator=g)
    for i, (u, v) in enumerate(corner.tolist()):
        rgb[i, :, v:v + 6, u:u + 6] = 255
    return {"rgb": rgb, "depth": torch.full((n, 1, size, size), 2.0).half(),
            "point_cm": torch.cat([corner.float() - size / 2, torch.zeros(n, 1)], dim=1),
            "normal": torch.tensor([[0.0, 0.0, 1.0]]).repeat(n, 1),
            "direction": torch.tensor([[1.0, 0.0, 0.0]]).repeat(n, 1)}


def test_a_short_fit_lowers_the_loss_and_the_estimator_round_trips(tmp_path):
    torch.set_num_threads(1)
    data = _tiny_dataset()
    model, info = fit_vision_estimator(data, None, FitConfig(epochs=10, batch_size=8, lr=3e-3), image_size=32)
    losses = [h["train_loss"] for h in info["history"]]
    assert losses[-1] < 0.7 * losses[0], losses
    path = model.save(tmp_path / "v.pt", metadata={"note": "tiny"})
    assert path.stat().st_size < 0.6 * sum(p.numel() * 4 for p in model.parameters())  # stored in float16
    loaded, meta = load_vision_estimator(path)
    x = vision_data.images(data, slice(0, 4))
    with torch.no_grad():
        for a, b in zip(model.eval()(x), loaded(x)):
            torch.testing.assert_close(a, b, atol=0.05 * float(a.abs().max()) + 1e-3, rtol=0.0)
    assert meta == {"note": "tiny"} and loaded.image_size == 32
    with pytest.raises(ValueError, match="expects"):
        loaded(torch.zeros(1, 4, 16, 16))
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot be read"):
        load_vision_estimator(tmp_path / "bad.pt")


def test_vision_greedy_acts_on_the_camera_alone():
    policy = VisionGreedy(VisionEstimator(image_size=32))
    env = load("case2", seed=0, max_actions=6, camera_size=policy.camera_size)  # not privileged
    ts = env.reset()
    steps = 0
    while not ts.last():
        assert not set(spec.PRIVILEGED_KEYS) & set(ts.observation)
        action = policy(ts)
        assert 0 <= action < spec.NUM_ACTIONS
        ts = env.step(action)
        steps += 1
    assert steps >= 1 and abs(np.linalg.norm(policy.last_estimate[spec.BOUNDARY_NORMAL]) - 1.0) < 1e-5
    with pytest.raises(KeyError, match="camera_size=32"):
        policy(load("case2", seed=0, max_actions=2).reset())


@pytest.mark.timeout(500)
def test_app_trains_a_vision_estimator_and_evaluate_runs_vision_greedy_on_it(tmp_path):
    run_dir = tmp_path / "est"
    out = run_python(["-m", "velcro_rl.baselines.train_estimator", "kind=vision", "data.episodes=4", "data.workers=1",
                "data.max_actions=15", "data.image_size=32", "data.image_rate=0.5", "fit.epochs=1",
                "fit.held_out=0.5", "progress=false", f"hydra.run.dir={run_dir}"])
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["kind"] == "vision" and summary["episodes"] == 4 and summary["image_size"] == 32
    assert summary["images"] == summary["train_images"] + summary["held_out_images"] > 0
    model, meta = load_vision_estimator(run_dir / "estimator.pt")
    assert "kind=vision" in meta["command"] and model.image_size == 32
    _errors_benchmark_reads_the_fit_s_held_out_images(run_dir, summary, tmp_path)
    result = tmp_path / "vg.json"
    out = run_python(["-m", "velcro_rl.evaluate", "agent=vision_greedy", f"checkpoint={run_dir / 'estimator.pt'}",
                "case=2", "episodes=1", "+env.task_kwargs.max_actions=5", "progress=false", f"output={result}",
                f"hydra.run.dir={tmp_path / 'eval'}"])
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(result.read_text())
    assert report["agent"] == "vision_greedy" and report["estimator"].endswith("estimator.pt")
    assert report["summary"]["episodes"] == 1 and 1 <= report["episodes"][0]["finish_time"] <= 5


def _errors_benchmark_reads_the_fit_s_held_out_images(run_dir, summary, tmp_path):
    """studies/baselines/vision_estimator_errors.py on the app's own estimator and dataset: the same held-out
    images, each binned by peeled extent and by what the camera sees; a dataset the estimator was not
    fitted on is refused."""
    script = str(Path(__file__).resolve().parents[1] / "studies" / "baselines" / "vision_estimator_errors.py")
    out_json = tmp_path / "errors.json"
    out = run_python([script, "--estimator", str(run_dir / "estimator.pt"), "--dataset", str(run_dir / "dataset.pt"),
                      "--out", str(out_json)])
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out_json.read_text())
    assert report["held_out_images"] == summary["held_out_images"]
    assert sum(row["images"] for row in report["by_peeled"].values()) == summary["held_out_images"]
    assert sum(row["images"] for row in report["by_view"].values()) == summary["held_out_images"]
    assert report["all"]["position_cm_median"] == pytest.approx(summary["held_out_errors"]["position_cm_median"],
                                                               rel=0.05)
    other = vision_data.load_image_dataset(run_dir / "dataset.pt")
    other["config"]["seed"] += 1
    vision_data.save_image_dataset(other, tmp_path / "other.pt")
    out = run_python([script, "--estimator", str(run_dir / "estimator.pt"), "--dataset", str(tmp_path / "other.pt"),
                      "--out", str(tmp_path / "no.json")])
    assert out.returncode != 0 and "not the one this estimator was fitted on" in out.stderr


def test_the_shipped_vision_estimator_loads_and_says_how_it_was_made():
    """pretrained/vision_estimator.pt is what `evaluate agent=vision_greedy` uses by default."""
    from velcro_rl.baselines.vision_greedy import DEFAULT_VISION_ESTIMATOR

    model, meta = load_vision_estimator(DEFAULT_VISION_ESTIMATOR)
    assert meta["kind"] == "vision" and meta["episodes"] == 1000 and "kind=vision" in meta["command"]
    assert meta["images"] > 4000 and meta["held_out_errors"]["position_cm_median"] < 10.0
    policy = VisionGreedy()  # the default file
    ts = load("case1", seed=0, max_actions=3, camera_size=policy.camera_size).reset()
    assert 0 <= policy(ts) < spec.NUM_ACTIONS


def test_camera_view_projects_the_flat_strip_onto_its_own_depth_and_hides_what_lies_beneath():
    """The occlusion test's projection against the real depth buffer: on a level strip, points of the
    attached part land on pixels whose depth is their own (seen), a point 20 cm under the table is
    behind it (hidden), and a point far to the side is outside the frame."""
    from velcro_rl.baselines.occlusion import CameraView

    env = load("case1", seed=0, privileged=True)
    ts = env.reset()
    camera = CameraView.of(env.physics, spec.CAMERA)
    depth = env.physics.rgbd(96)[3]
    point = np.asarray(ts.observation[spec.BOUNDARY_POINT])
    along = np.asarray(ts.observation[spec.BOUNDARY_DIRECTION])
    normal = np.asarray(ts.observation[spec.BOUNDARY_NORMAL])
    for distance in (0.2, 0.35, 0.5):  # on the attached part, clear of the gripper at the strip's end
        p = point + distance * along
        column, row, z = camera.project(p, 96)
        assert abs(float(depth[int(row), int(column)]) - z) < 0.02, (distance, depth[int(row), int(column)], z)
        assert camera.boundary_visible(depth, p) is True
    assert camera.boundary_visible(depth, point + 0.35 * along - 0.2 * normal) is False
    assert camera.boundary_visible(depth, point + np.array([5.0, 0.0, 0.0])) is None


@pytest.mark.timeout(300)
def test_vision_greedy_view_scores_every_decision_of_the_episodes_it_runs(tmp_path):
    """studies/baselines/vision_greedy_view.py: one decision row per move of vision-greedy's own episode, each
    frame seen, hidden or out of frame."""
    estimator = VisionEstimator(image_size=32).save(tmp_path / "v.pt")
    out_json = tmp_path / "view.json"
    script = str(Path(__file__).resolve().parents[1] / "studies" / "baselines" / "vision_greedy_view.py")
    out = run_python([script, "--estimator", str(estimator), "--episodes", "1", "--cases", "2", "--workers", "1",
                      "--out", str(out_json)])
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out_json.read_text())
    case = report["cases"]["2"]
    decisions = report["decisions"]["2"]
    assert case["episodes"] == 1 and len(decisions) == sum(case["finish_times"]) == case["all"]["decisions"] > 0
    assert case["seen"]["decisions"] + case["hidden"]["decisions"] + case["out_of_frame"] == len(decisions)
    assert case["hidden_share"] == pytest.approx(case["hidden"]["decisions"] / len(decisions))
    lost = case["lost_hold"] > 0  # an untrained estimator loses the hold within the episode or times out
    assert case["before_lost_hold"]["decisions"] == (min(3, len(decisions)) if lost else 0)  # LAST_MOVES
