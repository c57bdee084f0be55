"""Which open-loop pulls peel? Success of the paper's open loop by the pull's angle to the strip.

Reads open-loop evaluations written by ``python -m velcro_rl.evaluate agent=open_loop`` (default: the
committed ``results/baselines/open_loop_case{1,2,3}.json``). It runs no simulation: each episode's
direction is drawn again from its seed, the way ``velcro_rl.evaluation.rollouts.run_baseline_episodes`` draws it
(:func:`episode_direction`). Each direction is expressed in the strip's frame at the handle: the
angle ``alpha`` from the outward surface normal, and the azimuth of its part along the surface,
measured from the strip's direction toward the attached part (0) around the normal. The script
tabulates success by azimuth band and alpha band, and counts the directions that point into the
surface (alpha > 90 degrees: on tilted strips part of the upper hemisphere lies below the surface).

Why: the issue's bars for the open loop (40 / 25 / 15 %) are the paper's figures plus a margin.
This table shows where our successes come from, so a bar can be argued against the peel law.

Usage::

    .venv/bin/python studies/mechanics/open_loop_cone.py
    .venv/bin/python studies/mechanics/open_loop_cone.py --files results/open_loop_full_test_sets/case2.json

The LAST stdout line is JSON: per file, the success rate, the share of directions into the surface,
and the table ``bands[azimuth band][alpha band] = [successes, episodes]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit  # noqa: E402

AZIMUTH_BANDS = ((0, 45), (45, 90), (90, 135), (135, 180))
ALPHA_BANDS = ((0, 20), (20, 45), (45, 70), (70, 90))


def episode_direction(episode_seed: int) -> np.ndarray:
    """The direction ``OpenLoop`` follows in an evaluation episode seeded ``episode_seed``.

    ``run_baseline_episodes`` builds ``OpenLoop(seed=episode_seed)`` and calls its ``reset()`` (one
    draw); the first timestep resets it again (a second draw), which is the direction it follows.
    ``tests/test_benchmarks.py`` checks this against the policy itself.
    """
    from velcro_rl.baselines.scripted import upper_hemisphere_direction

    rng = np.random.default_rng(episode_seed)
    upper_hemisphere_direction(rng)
    return upper_hemisphere_direction(rng)


def strip_angles(direction: np.ndarray, geometry: dict) -> tuple[float, float]:
    """``(alpha, azimuth)`` in degrees of ``direction`` in the strip's frame at the handle end."""
    from velcro_rl.envs.geometry import Geometry

    geo = Geometry(kind=geometry["kind"], offset=tuple(geometry["offset"]), euler=tuple(geometry["euler"]),
                   radius=geometry["radius"])
    _, tangent, normal = geo.surface_frame(np.zeros(1), np.zeros(1))
    t, n = tangent[0], normal[0]
    alpha = float(np.degrees(np.arccos(np.clip(direction @ n, -1.0, 1.0))))
    along = direction - (direction @ n) * n
    azimuth = float(np.degrees(np.arctan2(along @ np.cross(n, t), along @ t)))
    return alpha, azimuth


def tabulate(report: dict) -> dict:
    """Success by (|azimuth|, alpha) band for one evaluation report (its ``seed`` and ``episodes``)."""
    rows = []
    for episode in report["episodes"]:
        direction = episode_direction(int(report["seed"]) + int(episode["index"]))
        alpha, azimuth = strip_angles(direction, episode["geometry"])
        rows.append((alpha, abs(azimuth), bool(episode["success"])))
    rows = np.array(rows, dtype=float)
    into = rows[:, 0] > 90
    bands = {}
    for az_lo, az_hi in AZIMUTH_BANDS:
        in_az = (rows[:, 1] >= az_lo) & (rows[:, 1] < az_hi) & ~into
        bands[f"{az_lo}-{az_hi}"] = {
            f"{a_lo}-{a_hi}": [int(rows[m, 2].sum()), int(m.sum())]
            for a_lo, a_hi in ALPHA_BANDS
            for m in [in_az & (rows[:, 0] >= a_lo) & (rows[:, 0] < a_hi)]
        }
    return {"episodes": len(rows), "success": float(rows[:, 2].mean()), "into_surface": float(into.mean()),
            "into_surface_successes": int(rows[into, 2].sum()), "bands": bands}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--files", nargs="+", type=Path,
                   default=[REPO / "results" / "baselines" / f"open_loop_case{c}.json" for c in (1, 2, 3)])
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "open_loop_cone" / "open_loop_cone.json")
    args = p.parse_args(argv)
    result = {"benchmark": "open_loop_cone", "files": {}}
    for path in args.files:
        report = json.loads(Path(path).read_text())
        if report.get("agent") != "open_loop":
            raise SystemExit(f"{path}: not an open-loop evaluation (agent={report.get('agent')!r})")
        table = tabulate(report)
        result["files"][str(path)] = table
        print(f"\n== {path} (case {report.get('case')}): {table['episodes']} episodes, success "
              f"{100 * table['success']:.0f} %, into the surface {100 * table['into_surface']:.0f} % "
              f"({table['into_surface_successes']} peeled)")
        print("  |azimuth| \\ alpha " + "".join(f"{lo:>3}-{hi:<3}    " for lo, hi in ALPHA_BANDS))
        for band, cells in table["bands"].items():
            print(f"  {band:>9}         " + "".join(f"{s:>3}/{n:<3}     " for s, n in cells.values()))
    result["machine"] = machine_info()
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
