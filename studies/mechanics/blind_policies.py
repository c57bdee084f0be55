"""Blind policies against the velcro mechanics: can a strip be peeled without looking at anything?

Sections (``--only`` selects a subset):

* ``lift``: a constant straight-up pull (+z every step) on the first ``--lift-episodes`` geometries of
  each test case. On an inextensible strip a lift peels only where a tilt leans +z toward the
  attached part (docs/simulator.md).
* ``directions``: ``--directions`` fixed directions spread evenly over the upper hemisphere (a
  Fibonacci lattice), each followed as a straight line with the six primitives
  (``OpenLoop(direction=..., mode="ray")``), on the first ``--direction-episodes`` geometries of
  test cases 2 and 3. If any fixed direction did well, a policy could ignore touch.

Each episode runs in a worker process (``--workers``). Prints tables; the LAST stdout line is one
JSON object with ``lift`` (success rate, mean finish time of the successes, mean peeled fraction per
case) and ``directions`` (per direction and case: success rate) plus ``directions_best`` (the best
direction's success per case).

Usage::

    .venv/bin/python studies/mechanics/blind_policies.py                  # ~5 min on 2 cores
    .venv/bin/python studies/mechanics/blind_policies.py --quick          # seconds, for the smoke test
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from multiprocessing import get_context
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
import _common  # noqa: E402
from _common import machine_info, save_and_emit  # noqa: E402

SECTIONS = ("lift", "directions")


def hemisphere_directions(count: int) -> np.ndarray:
    """[count, 3] unit vectors spread evenly over the upper hemisphere (a Fibonacci lattice in z)."""
    k = np.arange(count) + 0.5
    z = 1.0 - k / count  # uniform in z on (0, 1): equal areas of the hemisphere
    phi = np.pi * (3.0 - np.sqrt(5.0)) * np.arange(count)
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _episode(job) -> dict:
    """One episode: ``(case, index, policy, direction)``; policy "lift" or "ray"."""
    case, index, policy_name, direction, overrides = job
    from velcro_rl.baselines import OpenLoop
    from velcro_rl.envs import load, spec, test_set

    env = load(test_set(case)[index], **overrides)
    policy = (lambda timestep: 4) if policy_name == "lift" else OpenLoop(direction=direction, mode="ray")
    timestep, actions = env.reset(), 0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        actions += 1
    return {"case": case, "index": index, "policy": policy_name,
            "direction": None if direction is None else [float(v) for v in direction],
            "outcome": spec.Outcome(env.task.outcome).name.lower(), "actions": actions,
            "peeled": float(timestep.observation[spec.STATUS][spec.STATUS_PEELED])}


def _summary(rows) -> dict:
    success = [r for r in rows if r["outcome"] == "success"]
    return {"episodes": len(rows), "success": len(success) / max(1, len(rows)),
            "t_f": float(np.mean([r["actions"] for r in success])) if success else None,
            "mean_peeled": float(np.mean([r["peeled"] for r in rows])) if rows else None,
            "outcomes": {o: sum(r["outcome"] == o for r in rows) for o in sorted({r["outcome"] for r in rows})}}


def _run(jobs, workers: int, desc: str) -> list[dict]:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    with get_context("spawn").Pool(workers) as pool:
        iterator = pool.imap(_episode, jobs, chunksize=1)
        if tqdm is not None:
            iterator = tqdm(iterator, total=len(jobs), desc=desc, file=sys.stderr, mininterval=2.0)
        return list(iterator)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default=",".join(SECTIONS))
    p.add_argument("--lift-episodes", type=int, default=100)
    p.add_argument("--directions", type=int, default=26)
    p.add_argument("--direction-episodes", type=int, default=20)
    p.add_argument("--direction-cases", default="2,3")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=_common.REPO / "benchmarks" / "out" / "blind_policies")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    _common.add_overrides_argument(p)
    args = p.parse_args(argv)
    args.only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = set(args.only) - set(SECTIONS)
    if unknown:
        p.error(f"unknown section(s) {sorted(unknown)}; choose from {SECTIONS}")
    args.direction_cases = [int(c) for c in args.direction_cases.split(",") if c.strip()]
    if args.quick:
        args.lift_episodes, args.directions, args.direction_episodes, args.workers = 1, 2, 1, 1
    args.overrides = _common.parse_overrides(args.set)
    if args.quick:
        args.overrides.setdefault("max_actions", 3)
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    machine = machine_info()
    start = time.perf_counter()
    result = {"benchmark": "blind_policies", "quick": args.quick, "overrides": args.overrides}
    rows = []
    if "lift" in args.only:
        jobs = [(case, i, "lift", None, args.overrides) for case in (1, 2, 3) for i in range(args.lift_episodes)]
        lift_rows = _run(jobs, args.workers, "lift")
        rows += lift_rows
        result["lift"] = {f"case{c}": _summary([r for r in lift_rows if r["case"] == c]) for c in (1, 2, 3)}
        print("\n== constant +z lift (first %d geometries of each test case)" % args.lift_episodes)
        for case, s in result["lift"].items():
            t_f = "-" if s["t_f"] is None else f"{s['t_f']:.1f}"
            print(f"{case}: success {100 * s['success']:5.1f} %, t_f {t_f}, mean peeled {s['mean_peeled']:.2f}, "
                  f"{s['outcomes']}")
    if "directions" in args.only:
        directions = hemisphere_directions(args.directions)
        jobs = [(case, i, "ray", d, args.overrides) for d in directions for case in args.direction_cases
                for i in range(args.direction_episodes)]
        dir_rows = _run(jobs, args.workers, "directions")
        rows += dir_rows
        table = []
        for d in directions:
            entry = {"direction": [round(float(v), 4) for v in d]}
            for case in args.direction_cases:
                mine = [r for r in dir_rows if r["case"] == case and np.allclose(r["direction"], d)]
                entry[f"case{case}"] = _summary(mine)["success"]
            table.append(entry)
        result["directions"] = table
        result["directions_best"] = {f"case{c}": max(e[f"case{c}"] for e in table) for c in args.direction_cases}
        print(f"\n== {args.directions} fixed directions, straight lines (first {args.direction_episodes} geometries)")
        for e in table:
            cells = "  ".join(f"case{c} {100 * e[f'case{c}']:5.1f} %" for c in args.direction_cases)
            print(f"  {np.round(e['direction'], 2)}  {cells}")
        print("best direction:", {k: f"{100 * v:.0f} %" for k, v in result["directions_best"].items()})
    result["machine"] = machine
    result["wall_s"] = round(time.perf_counter() - start, 1)
    return save_and_emit(args.out / "blind_policies.json", result, episodes=rows)


if __name__ == "__main__":
    main()
