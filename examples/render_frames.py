"""Render the velcro scene headless, in the same process as the TorchRL stack.

Loads one geometry of each kind (flat, tilted, cylinder, cuboid edge), peels each for ``--moves``
GeomGreedy primitives and renders the ``overview`` camera (RGB and depth) under ``MUJOCO_GL=egl``,
after importing ``velcro_rl.objectives`` and TorchRL (the combination that used to crash). Writes the
frames side by side as one PNG and prints, per geometry, how many pixels show attached (blue) and
peeled (orange) strip nodes; the last stdout line is JSON.

Usage::

    MUJOCO_GL=egl python examples/render_frames.py --out docs/figures/render_overview.png
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

# isort: off
import velcro_rl  # noqa: F401  (first: it orders the GL libraries so egl and torch share a process)
import velcro_rl.objectives  # noqa: F401
import torchrl  # noqa: F401
# isort: on
from velcro_rl.baselines import GeomGreedy
from velcro_rl.envs import Geometry, load

GEOMETRIES = {
    "flat": Geometry("flat"),
    "tilted": Geometry("flat", euler=(0.25, -0.3, 0.4)),
    "cylinder": Geometry("cylinder", euler=(0.2, -0.2, 0.6), radius=0.8),
    "cuboid": Geometry("cuboid", euler=(0.0, 0.0, 0.3)),
}


def strip_pixels(rgb: np.ndarray) -> tuple[int, int]:
    """Pixels of attached (blue) and peeled (orange) strip nodes, as the renderer colours them."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    blue = (b > 150) & (b > r + 60) & (b > g + 40)
    orange = (r > 100) & (r > g + 30) & (g > b + 40)
    return int(blue.sum()), int(orange.sum())


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="render_overview.png", help="PNG to write [render_overview.png]")
    ap.add_argument("--moves", type=int, default=40, help="GeomGreedy primitives before the frame [40]")
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--width", type=int, default=320)
    args = ap.parse_args(argv)
    import imageio.v3 as iio

    frames, rows = [], {}
    for name, geometry in GEOMETRIES.items():
        env = load(geometry, privileged=True, seed=0)
        policy, ts = GeomGreedy(), env.reset()
        for _ in range(args.moves):
            if ts.last():
                break
            ts = env.step(policy(ts))
        rgb = env.physics.render(args.height, args.width, camera_id="overview")
        depth = env.physics.render(args.height, args.width, camera_id="overview", depth=True)
        blue, orange = strip_pixels(rgb)
        rows[name] = {"peeled_fraction": round(env.physics.peeled_fraction(), 3), "attached_px": blue,
                      "peeled_px": orange, "depth_m": [round(float(depth.min()), 3), round(float(depth.max()), 3)]}
        print(f"{name:9s} peeled {100 * rows[name]['peeled_fraction']:5.1f} %   attached px {blue:5d}   "
              f"peeled px {orange:5d}")
        frames.append(rgb)
    iio.imwrite(args.out, np.concatenate(frames, axis=1))
    result = {"example": "render_frames", "MUJOCO_GL": os.environ.get("MUJOCO_GL"), "out": args.out,
              "moves": args.moves, "geometries": rows}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
