"""The examples under examples/ run (tiny budgets), as a user would start them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_macro_drqn_cartpole_example_trains_and_evaluates():
    """1,000 decisions (68 updates) fit the TD targets: the mean loss of the last 10 updates is under a
    fifth of the first 10's (measured 24-29x lower on seeds 0-2); most decisions repeat their action
    tau = 2 times, none more. That the greedy return grows is not asserted: at this budget (no target
    copy yet) it stays ~10 (8.5-10 on seeds 0-2; 3,000 decisions gave 10-21, 6,000 still 9.4 on seed 0)."""
    frames = 1000
    proc = subprocess.run([sys.executable, "examples/macro_drqn_cartpole.py", "--frames", str(frames),
                           "--eval-episodes", "2"], check=False, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    # 4 updates per 50-decision batch once the replay holds 200 decisions (68 on seeds 0-2): the first
    # and the last 10 updates are apart
    assert result["frames"] == frames and result["updates"] % 4 == 0 and result["updates"] >= 40, result
    assert result["loss_end"] < result["loss_start"] / 5, result
    counts = {int(k): n for k, n in result["macro_steps"].items()}
    assert set(counts) <= {1, 2} and sum(counts.values()) == frames and counts.get(2, 0) > 0.8 * frames, counts


def test_macro_action_transform_accepts_vector_observations():
    """The generalisation the example relies on: a [C] observation is one sample per step."""
    import torch
    from torchrl.envs import GymEnv, TransformedEnv

    from velcro_rl.envs.transforms import MacroActionTransform

    env = TransformedEnv(GymEnv("CartPole-v1"), MacroActionTransform(
        tau=3, stop_rule="displacement", delta=1e-6, displacement_fraction=1.0,
        tactile_key="observation", position_key="observation"))
    env.set_seed(0)
    td = env.reset()
    assert td["observation"].shape == (3, 4) and td["tactile_mask"].tolist() == [True, False, False]
    td["action"] = torch.tensor([1, 0])
    out = env.step(td)["next"]
    k = int(out["macro_steps"])
    assert k == 3  # every step moves the state by more than 1e-6: the action is repeated tau times
    assert out["tactile_mask"].sum() == k and env.observation_spec["observation"].shape == (3, 4)


def test_render_frames_example_draws_every_kind_of_geometry_under_egl(tmp_path):
    """examples/render_frames.py (the README's figure) under MUJOCO_GL=egl beside TorchRL: every
    geometry shows peeled strip nodes after a few GeomGreedy moves."""
    import os

    out = tmp_path / "frames.png"
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "examples/render_frames.py", "--moves", "15", "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["MUJOCO_GL"] == "egl" and out.stat().st_size > 0
    for name, row in result["geometries"].items():
        assert row["peeled_fraction"] > 0 and row["peeled_px"] > 20, (name, row)
