"""What vision-greedy sees, case by case: how often the camera's view of the boundary is blocked
while it peels, and how far off its estimate is then.

Runs vision-greedy (GeomGreedy on a vision estimator's boundary, default the shipped
``pretrained/vision_estimator.pt``) on the first ``--episodes`` geometries of each test case, as
``evaluate agent=vision_greedy`` does (env seed = geometry index). The environment is loaded with the
privileged observations so that every decision's frame can be scored against the true boundary;
the policy drops them before it acts (``EstimatedGreedy``), so the episodes are vision-greedy's own.
Per case: success, the share of decisions whose true boundary was hidden from the camera (something
drawn more than ``--tolerance`` in front of it, :mod:`velcro_rl.baselines.occlusion`), and the
median position / normal / direction errors on seen and on hidden frames. The paper blames
vision-greedy's fall on tilted and curved strips on self-occlusion; this measures it.
Prints a table; the LAST stdout line is JSON.

Usage::

    MUJOCO_GL=egl .venv/bin/python studies/baselines/vision_greedy_view.py --episodes 20
"""

from __future__ import annotations

import argparse
import os
import sys
from multiprocessing import get_context
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit, utc_now  # noqa: E402

LAST_MOVES = 3
"""Decisions before a lost hold that ``before_lost_hold`` scores (the moves that lost it)."""


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def run_case(payload: dict) -> dict:
    """Vision-greedy on the first ``episodes`` geometries of ``case``: per decision, seen or hidden
    and the estimate's errors; per episode, success."""
    import torch

    from velcro_rl.baselines.occlusion import CameraView
    from velcro_rl.baselines.vision_greedy import VisionGreedy
    from velcro_rl.envs import load, spec, test_set

    torch.set_num_threads(1)
    policy = VisionGreedy(payload["estimator"])
    decisions, successes, lost_holds, finish_times = [], [], [], []
    for index, geometry in enumerate(test_set(payload["case"])[: payload["episodes"]]):
        env = load(geometry, seed=index, privileged=True, camera_size=policy.camera_size)
        ts = env.reset()
        camera = CameraView.of(env.physics, spec.CAMERA)
        moves = 0
        while not ts.last():
            action = policy(ts)
            estimate, obs = policy.last_estimate, ts.observation
            truth = [np.asarray(obs[k], np.float64) for k in spec.PRIVILEGED_KEYS]
            seen = camera.boundary_visible(np.asarray(obs[spec.RGBD])[3], truth[0], payload["tolerance"])
            decisions.append({
                "episode": index, "move": moves, "seen": -1 if seen is None else int(seen),
                "position_cm": 100.0 * float(np.linalg.norm(estimate[spec.BOUNDARY_POINT] - truth[0])),
                "normal_deg": _angle_deg(estimate[spec.BOUNDARY_NORMAL], truth[1]),
                "direction_deg": _angle_deg(estimate[spec.BOUNDARY_DIRECTION], truth[2]),
            })
            ts = env.step(action)
            moves += 1
        status = np.asarray(ts.observation[spec.STATUS], np.float64).reshape(-1)
        successes.append(bool(status[spec.STATUS_SUCCESS] > 0.5))
        lost_holds.append(bool(status[spec.STATUS_LOST_HOLD] > 0.5))
        finish_times.append(moves)
    return {"case": payload["case"], "decisions": decisions, "successes": successes, "lost_holds": lost_holds,
            "finish_times": finish_times}


def summarise(rows: dict) -> dict:
    """One case's success, hidden share and median errors (all, seen, hidden frames)."""
    seen = np.array([d["seen"] for d in rows["decisions"]])

    def medians(mask):
        out = {"decisions": int(mask.sum())}
        for key in ("position_cm", "normal_deg", "direction_deg"):
            values = np.array([d[key] for d in rows["decisions"]])[mask]
            out[f"{key}_median"] = float(np.median(values)) if mask.any() else None
        return out

    # The last LAST_MOVES decisions of each episode that lost the hold: what the policy acted on then.
    episode = np.array([d["episode"] for d in rows["decisions"]])
    move = np.array([d["move"] for d in rows["decisions"]])
    lost = np.array(rows["lost_holds"], bool)
    ends = np.array(rows["finish_times"])
    before_loss = lost[episode] & (move >= ends[episode] - LAST_MOVES)
    return {"episodes": len(rows["successes"]), "success": float(np.mean(rows["successes"])),
            "lost_hold": float(np.mean(lost)), "finish_times": rows["finish_times"],
            "hidden_share": float(np.mean(seen == 0)), "all": medians(np.ones(len(seen), bool)),
            "seen": medians(seen == 1), "hidden": medians(seen == 0), "out_of_frame": int(np.sum(seen == -1)),
            "before_lost_hold": {**medians(before_loss),
                                 "hidden_share": float(np.mean(seen[before_loss] == 0)) if before_loss.any() else None}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimator", default=str(REPO / "pretrained" / "vision_estimator.pt"))
    parser.add_argument("--episodes", type=int, default=20, help="first N geometries of each case")
    parser.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--workers", type=int, default=2, help="processes (one case each at a time)")
    parser.add_argument("--tolerance", type=float, default=None, help="depth slack of the visibility test (m)")
    parser.add_argument("--out", default=str(REPO / "results" / "baselines" / "vision_greedy_view.json"))
    args = parser.parse_args()
    from velcro_rl.baselines.occlusion import DEFAULT_TOLERANCE_M

    tolerance = DEFAULT_TOLERANCE_M if args.tolerance is None else float(args.tolerance)
    payloads = [{"case": c, "episodes": args.episodes, "estimator": args.estimator, "tolerance": tolerance}
                for c in args.cases]
    if args.workers > 1 and len(payloads) > 1:
        with get_context("spawn").Pool(min(args.workers, len(payloads))) as pool:
            rows = pool.map(run_case, payloads)
    else:
        rows = [run_case(p) for p in payloads]
    cases = {str(r["case"]): summarise(r) for r in rows}

    print(f"{'case':<6}{'success':>9}{'hidden':>8}{'pos cm seen/hidden':>21}{'normal seen/hidden':>21}"
          f"{'dir seen/hidden':>18}{'before a lost hold: hidden, pos, normal, dir':>46}")
    for case, s in cases.items():
        def pair(key):
            a, b = s["seen"][f"{key}_median"], s["hidden"][f"{key}_median"]
            return f"{'-' if a is None else f'{a:.1f}'} / {'-' if b is None else f'{b:.1f}'}"
        b = s["before_lost_hold"]
        tail = ("-" if not b["decisions"] else f"{100 * b['hidden_share']:.0f} %, {b['position_cm_median']:.1f} cm, "
                f"{b['normal_deg_median']:.1f}, {b['direction_deg_median']:.1f} deg")
        print(f"{case:<6}{100 * s['success']:>8.0f}%{100 * s['hidden_share']:>7.0f}%{pair('position_cm'):>21}"
              f"{pair('normal_deg'):>21}{pair('direction_deg'):>18}{tail:>46}")
    result = {"benchmark": "vision_greedy_view", "date_utc": utc_now(), "estimator": args.estimator,
              "episodes": args.episodes, "tolerance_m": tolerance, "cases": cases}
    save_and_emit(Path(args.out), result, machine=machine_info(),
                  decisions={str(r["case"]): r["decisions"] for r in rows})


if __name__ == "__main__":
    main()
