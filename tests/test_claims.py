"""Small real-simulator tests behind README claims that had none (rotation order, tactile rate, the
time limit, what a primitive does, the baseline through the evaluate app, multiruns, console scripts)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from velcro_rl.envs import Geometry, TaskParams, load, spec
from velcro_rl.envs.geometry import rotation_matrix

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_rotation_order_is_ry_rx_rz():
    """R = Ry(theta_y) Rx(theta_x) Rz(theta_z), the authors' order, and the strip follows it."""
    euler = (0.3, -0.5, 1.1)
    np.testing.assert_allclose(rotation_matrix(euler), _ry(euler[1]) @ _rx(euler[0]) @ _rz(euler[2]), atol=1e-12)
    assert not np.allclose(rotation_matrix(euler), _rz(euler[2]) @ _rx(euler[0]) @ _ry(euler[1]), atol=1e-3)
    # the simulated strip: its far end (the strip runs along +x from the handle end) is where R puts it
    env = load(Geometry("flat", euler=euler))
    env.reset()
    rows = env.physics.params.rows
    nodes = env.physics.strip.positions.reshape(-1, rows, 3)  # [column, row, xyz]
    axis = nodes[-1].mean(0) - nodes[0].mean(0)
    expected = rotation_matrix(euler) @ np.array([1.0, 0.0, 0.0])
    assert np.degrees(np.arccos(np.clip(axis @ expected / np.linalg.norm(axis), -1, 1))) < 1.0


def test_tactile_is_15_samples_of_12_channels_at_30_hz():
    """Each action lasts 0.5 s of simulated time and yields [15, 12] tactile samples, one per 1/30 s."""
    env = load("case1", seed=0)
    ts = env.reset()
    assert ts.observation[spec.TACTILE].shape == (15, 12)
    t0 = env.physics.data.time
    ts = env.step(4)
    assert env.physics.data.time - t0 == pytest.approx(0.5, abs=1e-9)
    assert ts.observation[spec.TACTILE].shape == (15, 12)
    p = TaskParams()
    assert p.num_samples / p.action_duration == pytest.approx(30.0)
    assert p.steps_per_sample * p.timestep == pytest.approx(1.0 / 30.0)
    assert np.abs(ts.observation[spec.TACTILE]).sum(axis=1).min() > 0  # every sample was recorded


def test_default_time_limit_truncates_at_200_actions():
    env = load(Geometry("flat"), seed=0)
    ts, n = env.reset(), 0
    while not ts.last():
        ts = env.step((2, 3)[n % 2])  # sideways back and forth: never peels, never loses the hold
        n += 1
    assert n == 200 and env.task.outcome == spec.Outcome.TIME_LIMIT
    assert ts.discount == 1.0  # truncation, not termination


# (action, shortest and longest move along its axis as a share of delta, largest off-axis move in m)
PRIMITIVE_MOVES = [
    (0, 0.9, 1.1, 0.002), (2, 0.9, 1.1, 0.002), (3, 0.9, 1.1, 0.002),  # free moves: the full delta
    (1, 0.4, 0.95, 0.003), (4, 0.4, 0.95, 0.003), (5, 0.4, 0.95, 0.003),  # loaded moves fall short
]


@pytest.mark.parametrize("action,shortest,longest,off_axis", PRIMITIVE_MOVES)
def test_primitive_moves_the_gripper_along_its_axis(action, shortest, longest, off_axis):
    """A primitive moves the gripper along its world axis and nowhere else. Moves that do not load the
    strip (+x toward the attached part, sideways) go the whole delta (1.5 cm); -x and +z pull against
    the attached strip and -z presses the tab into the surface, so the position servo yields and
    they fall short (measured on the flat strip: 9.9, 12.8 and 7.8 mm)."""
    env = load(Geometry("flat"), seed=0)
    env.reset()
    before = env.physics.gripper_pose()[:3].copy()
    env.step(action)
    moved = env.physics.gripper_pose()[:3] - before
    direction = np.asarray(spec.ACTION_DIRECTIONS[action])
    delta = TaskParams().delta
    assert shortest * delta <= moved @ direction <= longest * delta, moved
    assert np.linalg.norm(moved - (moved @ direction) * direction) < off_axis, moved


def _run(args, timeout=200, **env_extra):
    env = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline", HYDRA_FULL_ERROR="1", **env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), str(ROOT), env.get("PYTHONPATH", "")])
    return subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def test_evaluate_app_runs_geom_greedy_on_the_real_simulator(tmp_path):
    out = _run([sys.executable, "-m", "velcro_rl.evaluate", "agent=geom_greedy", "case=2", "episodes=1",
                "progress=false", f"output={tmp_path / 'gg.json'}", f"hydra.run.dir={tmp_path}"])
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((tmp_path / "gg.json").read_text())
    assert report["summary"]["eta"] == 1.0 and report["episodes"][0]["geometry"]["kind"] == "flat"
    assert 40 <= report["summary"]["t_f"] <= 120


def test_hydra_multirun_runs_every_job(tmp_path):
    out = _run([sys.executable, "-m", "velcro_rl.train", "-m", "experiment=smoke", "agent=reactive,singlestep",
                "+env.task_kwargs.max_actions=6", "env.norm_steps=10",  # the real simulator
                "logger=none", "train.total_frames=20", "train.frames_per_batch=10", "train.learning_starts=10",
                "eval.episodes=1", "train.progress=false", f"hydra.sweep.dir={tmp_path}"], timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    summaries = sorted(tmp_path.glob("*/summary.json"))
    assert len(summaries) == 2
    names = sorted(json.loads(p.read_text())["exp_name"] for p in summaries)
    assert names[0].startswith("reactive-") and names[1].startswith("singlestep-")


@pytest.mark.parametrize("script,args,code,text", [
    ("velcro-train", ["--cfg", "job", "agent=reactive"], 0, "name: reactive"),
    ("velcro-evaluate", ["--cfg", "job", "agent=open_loop"], 0, "name: open_loop"),
    ("velcro-report", ["/nonexistent/results"], 2, "no such file or folder"),
])
def test_console_scripts(script, args, code, text):
    exe = BIN / script
    assert exe.is_file(), f"{script} is not installed (pip install -e .)"
    out = _run([str(exe), *args], timeout=120)
    assert out.returncode == code, out.stderr[-2000:]
    assert text in out.stdout + out.stderr


def test_console_scripts_evaluate_and_report_on_the_real_simulator(tmp_path):
    """velcro-evaluate runs GeomGreedy on a real test geometry and velcro-report turns its JSON into
    Table I."""
    result = tmp_path / "eval" / "geom_greedy_case1.json"
    out = _run([str(BIN / "velcro-evaluate"), "agent=geom_greedy", "case=1", "episodes=1", "progress=false",
                f"output={result}", f"hydra.run.dir={tmp_path / 'run'}"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(result.read_text())["summary"]["eta"] == 1.0
    out = _run([str(BIN / "velcro-report"), str(result.parent), "--out", str(tmp_path / "report")])
    assert out.returncode == 0, out.stderr[-3000:]
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "| Geom-greedy (full obs.) | 100 % (100 %) |" in table, table


def test_the_named_environments_are_the_readmes_and_train_is_case_3s_distribution():
    """README: names flat, tilted, cylinder, cuboid, case1..case3, train (= case 3's distribution)."""
    import re

    from velcro_rl.envs import DISTRIBUTIONS, names

    readme = (ROOT / "README.md").read_text()
    line = re.search(r"^- Names: (.*?)\(= case 3's", readme, flags=re.M | re.S).group(1)
    assert sorted(re.findall(r"`(\w+)`", line)) == names()
    assert DISTRIBUTIONS["train"] is DISTRIBUTIONS["case3"]
    a, b = load("train", seed=7), load("case3", seed=7)  # the same draws, episode for episode
    for _ in range(3):
        a.reset(), b.reset()
        assert a.task.geometry == b.task.geometry
