"""Rendering under ``MUJOCO_GL=egl`` in the same process as torch, tensordict and torchrl.

Each test runs a fresh interpreter with ``MUJOCO_GL=egl`` (the GL backend is chosen once per process),
so the suite itself can run under any backend.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run_egl(code: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.timeout(150)
def test_egl_import_order_does_not_crash():
    """velcro_rl first, then the TorchRL stack that loads triton: no segmentation fault (was exit 139)."""
    out = _run_egl("import velcro_rl.envs, velcro_rl.objectives, velcro_rl.train, torchrl, tensordict; print('ok')")
    assert out.returncode == 0, (out.returncode, out.stderr[-3000:])
    assert out.stdout.strip().endswith("ok")


@pytest.mark.timeout(150)
def test_rendered_frame_shows_attached_and_peeled_strip():
    """The overview camera sees the strip: blue (attached) nodes at the start, orange (peeled) ones after a
    lift; depth rendering works too."""
    out = _run_egl(
        """
        import json
        import numpy as np
        import velcro_rl.envs, velcro_rl.objectives, torchrl
        from velcro_rl.envs import Geometry, load

        env = load(Geometry("cylinder", euler=(0.2, -0.2, 0.6), radius=0.8), privileged=True)

        def counts(img):
            r, g, b = (img[..., i].astype(int) for i in range(3))
            blue = (b > 150) & (b > r + 60) & (b > g + 40)
            orange = (r > 100) & (r > g + 30) & (g > b + 40)  # also when shaded edge-on
            return int(blue.sum()), int(orange.sum())

        from velcro_rl.baselines import GeomGreedy

        ts = env.reset()
        before = counts(env.physics.render(240, 320, camera_id="overview"))
        policy = GeomGreedy()
        for _ in range(40):  # peel about a third of the strip
            ts = env.step(policy(ts))
        peeled = float(env.physics.peeled_fraction())
        after = counts(env.physics.render(240, 320, camera_id="overview"))
        depth = env.physics.render(120, 160, camera_id="overview", depth=True)
        print(json.dumps({"before": before, "after": after, "peeled": peeled,
                          "depth": [float(depth.min()), float(depth.max())], "depth_shape": list(depth.shape)}))
        """
    )
    assert out.returncode == 0, (out.returncode, out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    (blue0, orange0), (blue1, orange1) = r["before"], r["after"]
    assert blue0 > 500, r  # the attached strip is drawn
    assert orange0 < 0.05 * blue0, r  # nothing peeled yet
    assert r["peeled"] > 0.15 and orange1 > orange0 + 100, r  # peeled nodes turn orange
    assert r["depth_shape"] == [120, 160] and 0.0 < r["depth"][0] < r["depth"][1], r


@pytest.mark.timeout(200)
def test_evaluate_records_readable_videos(tmp_path):
    """``evaluate ... video=1`` writes an MP4 of the first episode: one frame per move plus the reset,
    the scene beside the force panel; the second episode is not recorded."""
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-m", "velcro_rl.evaluate", "agent=geom_greedy", "case=1", "episodes=2", "video=1",
         "+env.task_kwargs.max_actions=12", "progress=false", f"hydra.run.dir={tmp_path}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=190)
    assert out.returncode == 0, out.stderr[-3000:]
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == ["case1_episode000.mp4"]
    report = json.loads((tmp_path / "eval_geom_greedy_case1.json").read_text())
    assert report["videos"] == [str(videos[0])]
    import imageio.v2 as imageio

    frames = [frame for frame in imageio.get_reader(videos[0])]  # (list() trips on its infinite length hint)
    assert len(frames) == 13 and frames[0].shape == (240, 640, 3)
    scene, panel = frames[-1][:, :320].astype(int), frames[-1][:, 320:].astype(int)
    assert ((scene[..., 2] > scene[..., 0] + 60) & (scene[..., 2] > 150)).sum() > 200  # the blue strip
    assert (panel.mean(-1) > 200).mean() > 0.5  # the white force panel


@pytest.mark.timeout(240)
def test_training_validation_logs_a_video_to_wandb(tmp_path):
    """eval.video=true on the real simulator: the validation episode is an MP4 in the run folder and a
    wandb.Video in the offline W&B run."""
    run_dir = tmp_path / "run"
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1", WANDB_MODE="offline")
    out = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", "experiment=smoke", "logger=wandb", "train.total_frames=20",
         "env=case1", "eval.episodes=1", "eval.video=true", "+env.task_kwargs.max_actions=6", "checkpoint.every_frames=0",
         "train.progress=false", f"hydra.run.dir={run_dir}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=230)
    assert out.returncode == 0, out.stderr[-3000:]
    videos = sorted((run_dir / "videos").glob("validation_*.mp4"))
    assert videos, "no validation video written"
    media = list((run_dir / "wandb").rglob("media/videos/eval/case1/video_*.mp4"))
    assert media, f"no video in the W&B run: {sorted(p.name for p in (run_dir / 'wandb').rglob('*'))[:40]}"
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "eval" and e.get("video") == str(videos[-1]) for e in events)


@pytest.mark.timeout(150)
def test_camera_without_gl_backend_names_the_fix():
    """A headless process without ``MUJOCO_GL=egl`` (here: glfw with no display) gets an error that names
    the fix, not MuJoCo's bare 'no OpenGL context'."""
    env = dict(os.environ, MUJOCO_GL="glfw", OMP_NUM_THREADS="1")
    env.pop("DISPLAY", None)
    code = """
        from velcro_rl.envs import load
        env = load("case1", seed=0)
        env.reset()
        try:
            env.physics.rgbd(32)
        except RuntimeError as err:
            print("ERROR:", err)
        """
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ERROR: cannot render the 'overview' camera's RGB-D image" in out.stdout, out.stdout[-2000:]
    assert "set MUJOCO_GL=egl (MUJOCO_GL is 'glfw')" in out.stdout
