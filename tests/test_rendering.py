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
