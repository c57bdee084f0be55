"""Does the peel law predict which blind straight pulls peel? The simulator's blind pulls against it.

The law (the issue "Make touch necessary" and docs/simulator.md): an inextensible strip peels at the
angle ``theta`` between the flap and the surface behind the front when the flap's tension is
``F = F90 / (1 - cos theta)``. A tab pulled from the start along a fixed unit direction ``d`` on a
flat strip: after a pull of length ``s`` the flap runs from the front to the tab and must be as long
as the peeled length ``D``, so ``(D - s d_t)^2 + s^2 (1 - d_t^2) = D^2`` with ``d_t = d . t`` (``t``
the surface tangent toward the attached part), which gives ``D = s / (2 d_t)`` and ``cos theta =
1 - 2 d_t^2``. The steady pull is then ``F = F90 / (2 d_t^2)``: it peels only while that is under
the pinch's hold ``H``, that is when

    d_t > c = sqrt(F90 / (2 H)),

and the pull must leave the surface (``d . n > 0``, ``n`` the outward normal). Nothing else enters:
not the azimuth as such (a pull 60 degrees to the side with ``d_t`` above ``c`` peels), not the
elevation. For a direction drawn uniformly from the upper hemisphere on a level strip ``d_t`` is
uniform on [-1, 1] (Archimedes' hat-box theorem), so the paper's open loop peels ``(1 - c) / 2`` of
level strips.

Two readings of the law are reported. ``steady``: the formula above with the tangent and normal at
the handle (exact for a long level strip). ``finite``: :func:`required_pull` solves the same
inextensible geometry step by step for the real strip (72 cm, the tab 2.7 cm above the handle end,
and a cylinder's turning surface) and takes the largest pull before the strip is off; the strip
peels when the pinch holds more. On a level strip ``finite`` tends to ``steady`` as the strip
lengthens (the flap starts near 90 degrees, so a shallow pull needs less on the real strip).

Parts (all without simulation; F90 and H come from ``studies/mechanics/peel_test.py``'s JSON):

* ``episodes``: every committed blind episode (the open-loop evaluations, whose directions are drawn
  again from their seeds as in ``open_loop_cone.py``; the lift and the 26 fixed directions of
  ``blind_policies.py``): the law's verdict against the simulator's outcome, with the agreement.
* ``expected``: the law's expected success of the paper's open loop and of the lift on the test sets,
  over ``--directions`` uniform directions per geometry, for each hold in ``--holds`` (what a change
  of the pinch would do to those rates, before any simulation). Flat and cylinder strips only.

Usage::

    .venv/bin/python studies/mechanics/open_loop_law.py
    .venv/bin/python studies/mechanics/open_loop_law.py --peel-test outputs/peel/peel_test.json \
        --open-loop outputs/ol/open_loop_case2.json --blind

The LAST stdout line is JSON: ``law`` (F90, H, c), ``episodes`` (per source: episodes, simulated and
predicted success, agreement) and ``expected`` (per case and hold).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit  # noqa: E402
from open_loop_cone import episode_direction  # noqa: E402

TAB_HEIGHT = 0.027
"""m: the pinch sits this far above the strip's handle end (``ModelParams.pinch_height``, world z)."""
PULL_STEP = 0.01
"""m of tab travel between two solutions of the finite-strip geometry."""


def threshold(f90: float, hold: float) -> float:
    """The least ``d . t`` of a straight pull that peels: ``sqrt(F90 / (2 H))`` (module docstring)."""
    if not (f90 > 0 and hold > 0):
        raise ValueError(f"F90 and the hold must be positive, got F90={f90!r}, hold={hold!r}")
    return float(np.sqrt(f90 / (2.0 * hold)))


def _geometry(geometry):
    from velcro_rl.envs.geometry import Geometry

    if isinstance(geometry, Geometry):
        return geometry
    return Geometry(kind=geometry["kind"], offset=tuple(geometry["offset"]), euler=tuple(geometry["euler"]),
                    radius=geometry.get("radius", 1.0), edge=geometry.get("edge", 0.35))


def steady_peels(directions: np.ndarray, geometry, c: float) -> np.ndarray:
    """The steady law at the handle: ``d . t > c`` and ``d . n > 0`` for ``directions [..., 3]`` (world)."""
    _, tangent, normal = _geometry(geometry).surface_frame(np.zeros(1), np.zeros(1))
    return (directions @ tangent[0] > c) & (directions @ normal[0] > 0.0)


def _centreline(s: np.ndarray, radius: np.ndarray, cylinder: np.ndarray):
    """Strip-frame centreline point and tangent at arc length ``s`` (rows: flat or cylinder)."""
    phi = np.where(cylinder, s / radius, 0.0)
    x = np.where(cylinder, radius * np.sin(phi), s)
    z = np.where(cylinder, radius * (np.cos(phi) - 1.0), 0.0)
    point = np.stack([x, np.zeros_like(s), z], -1)
    tangent = np.stack([np.cos(phi), np.zeros_like(s), -np.sin(phi)], -1)
    return point, tangent


def required_pull(directions: np.ndarray, geometries: list, f90: float, strip_length: float,
                  tab_height: float = TAB_HEIGHT, iterations: int = 18) -> np.ndarray:
    """The largest pull (N) that peeling the whole strip takes, for one straight pull per row.

    Row ``i`` pulls the tab from its start (``tab_height`` above the handle end) along
    ``directions[i]`` (world) on ``geometries[i]`` (flat or cylinder). Every ``PULL_STEP`` of travel
    the front ``s_f`` is solved from inextensibility (the straight flap from the front to the tab is
    as long as the peeled length plus the tab: ``|T - P(s_f)| = s_f + tab_height``, by bisection;
    the gap shrinks monotonically in ``s_f``), the peel angle ``theta`` is read between the flap and
    the surface behind the front, and the pull is ``F90 / (1 - cos theta)``. The maximum over the
    travel until the whole strip is off is returned: the strip peels when the pinch holds more.
    ``inf`` for a pull into the surface or one that never frees the strip. On a flat strip this tends
    to the steady ``F90 / (2 d_t^2)`` as the strip lengthens: the flap starts near 90 degrees (the
    tab above the handle end) and reaches the steady angle only over the peel.
    """
    geos = [_geometry(g) for g in geometries]
    rot = np.stack([g.rotation for g in geos])                                   # strip -> world
    d = np.einsum("nk,nkj->nj", np.asarray(directions, float), rot)              # strip frame
    up = rot[:, 2, :]                                                             # world z, strip frame
    cylinder = np.array([g.kind == "cylinder" for g in geos])
    radius = np.array([g.radius if g.kind == "cylinder" else 1.0 for g in geos])
    unsupported = sorted({g.kind for g in geos} - {"flat", "cylinder"})
    if unsupported:
        raise ValueError(f"required_pull models flat and cylinder strips, not {unsupported}")
    n = len(geos)
    tab0 = tab_height * up
    peak = np.zeros(n)
    active = d[:, 2] > -1e-9                      # the pull leaves the surface at the handle (n = +z)
    freed = np.zeros(n, bool)
    front = np.zeros(n)
    travel = 0.0
    while active.any() and travel < 2.5 * (strip_length + tab_height):
        travel += PULL_STEP
        tab = tab0 + travel * d

        def gap(s_f):
            point, _ = _centreline(s_f, radius, cylinder)
            return np.linalg.norm(tab - point, axis=-1) - (s_f + tab_height)

        done = active & (gap(np.full(n, strip_length)) > 0)
        taut = gap(front) > 0
        lo, hi = front.copy(), np.full(n, strip_length)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            beyond = gap(mid) > 0
            lo, hi = np.where(beyond, mid, lo), np.where(beyond, hi, mid)
        front = np.where(taut & ~done, hi, front)
        point, tangent = _centreline(front, radius, cylinder)
        flap = tab - point
        flap /= np.linalg.norm(flap, axis=-1, keepdims=True)
        one_minus_cos = 1.0 + np.einsum("nk,nk->n", flap, tangent)
        pull = np.where(taut, f90 / np.maximum(one_minus_cos, 1e-12), 0.0)
        still = active & ~done
        peak = np.where(still, np.maximum(peak, pull), peak)
        freed |= done
        active &= ~done
    return np.where(freed, peak, np.inf)


def _strip_length() -> float:
    from velcro_rl.envs.model import ModelParams

    return float(ModelParams().strip_length)


READINGS = ("steady", "finite")
"""The law's two readings: the steady ``d . t > c`` at the handle, and :func:`required_pull` under H."""


def _tally(sim: np.ndarray, verdicts: dict[str, np.ndarray], kinds: list[str]) -> dict:
    """Simulated outcomes against each reading of the law, for all rows and per surface kind."""
    kinds = np.asarray(kinds)
    out = {}
    for name in ("all", *sorted(set(kinds.tolist()))):
        m = np.ones(len(sim), bool) if name == "all" else kinds == name
        entry = {"episodes": int(m.sum()), "simulated": float(sim[m].mean())}
        for reading, law in verdicts.items():
            entry[reading] = {"predicted": float(law[m].mean()), "agreement": float((law[m] == sim[m]).mean()),
                              "peeled_against_law": int((sim[m] & ~law[m]).sum()),
                              "failed_against_law": int((~sim[m] & law[m]).sum())}
        out[name] = entry
    return out


def _judge(sim, directions, geometries, f90: float, hold: float, length: float) -> dict:
    c = threshold(f90, hold)
    steady = np.array([bool(steady_peels(d, g, c)) for d, g in zip(directions, geometries)])
    finite = required_pull(np.asarray(directions), geometries, f90, length) < hold
    kinds = [_geometry(g).kind for g in geometries]
    return _tally(np.asarray(sim, bool), {"steady": steady, "finite": finite}, kinds)


def open_loop_episodes(report: dict, limit: int | None = None) -> tuple[list, list, list]:
    """``(simulated success, direction, geometry)`` lists for an open-loop evaluation report (its
    first ``limit`` episodes); each direction drawn again from the episode's seed."""
    if report.get("agent") != "open_loop":
        raise SystemExit(f"not an open-loop evaluation (agent={report.get('agent')!r})")
    episodes = report["episodes"][:limit]
    return ([bool(e["success"]) for e in episodes],
            [episode_direction(int(report["seed"]) + int(e["index"])) for e in episodes],
            [e["geometry"] for e in episodes])


def blind_episodes(report: dict, limit: int | None = None) -> dict[str, tuple[list, list, list]]:
    """The same lists for ``blind_policies.py``'s lift and fixed-direction episodes, per policy and
    case (the first ``limit`` of each)."""
    from velcro_rl.envs.geometry import test_set

    sets: dict[int, list] = {}
    out: dict[str, tuple[list, list, list]] = {}
    for episode in report["episodes"]:
        case = int(episode["case"])
        key = f"{'lift' if episode['policy'] == 'lift' else 'fixed_directions'}_case{case}"
        sim, dirs, geos = out.setdefault(key, ([], [], []))
        if limit is not None and len(sim) >= limit:
            continue
        sim.append(episode["outcome"] == "success")
        dirs.append(np.array([0.0, 0.0, 1.0]) if episode["policy"] == "lift" else np.asarray(episode["direction"]))
        geos.append(sets.setdefault(case, test_set(case))[int(episode["index"])])
    return out


def uniform_hemisphere(count: int, rng: np.random.Generator) -> np.ndarray:
    """``[count, 3]`` directions uniform on the upper hemisphere (as ``OpenLoop`` draws them)."""
    v = rng.normal(size=(count, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def expected_rates(case: int, holds: list[float], f90: float, directions: int, geometries: int | None,
                   length: float, seed: int = 0) -> dict:
    """The law's expected open-loop and lift success on test case ``case`` for each hold (both readings)."""
    from velcro_rl.envs.geometry import test_set

    geos = test_set(case)[:geometries]
    d = uniform_hemisphere(directions, np.random.default_rng(seed))
    lift = np.array([0.0, 0.0, 1.0])
    rows_d = np.tile(d, (len(geos), 1))
    rows_g = [g for g in geos for _ in range(directions)]
    open_loop_pull = required_pull(rows_d, rows_g, f90, length)
    lift_pull = required_pull(np.tile(lift, (len(geos), 1)), geos, f90, length)
    out = {}
    for hold in holds:
        c = threshold(f90, hold)
        out[f"{hold:g}"] = {
            "c": c,
            "open_loop": {"steady": float(np.mean([steady_peels(d, g, c).mean() for g in geos])),
                          "finite": float((open_loop_pull < hold).mean())},
            "lift": {"steady": float(np.mean([steady_peels(lift, g, c) for g in geos])),
                     "finite": float((lift_pull < hold).mean())},
        }
    return {"geometries": len(geos), "directions": directions, "holds": out}


def heading_turns_of(geometry) -> int:
    """The grasp frame's quarter turns for ``geometry``: the palm is aligned with the strip's heading
    (``VelcroPhysics.palm_heading``), here taken as the handle tangent's horizontal azimuth."""
    from velcro_rl.envs.frames import heading_turns

    _, tangent, _ = _geometry(geometry).surface_frame(np.zeros(1), np.zeros(1))
    return heading_turns(float(np.arctan2(tangent[0, 1], tangent[0, 0])))


def grasp_frame_rates(geometries: list, frame_directions: np.ndarray, f90: float, hold: float,
                      length: float) -> np.ndarray:
    """The finite law's success of each fixed grasp-frame direction (``[K, 3]``) over ``geometries``:
    a blind pull that knows the heading (the frame of ``grasp_frame=True``)."""
    from velcro_rl.envs.frames import turn_matrix

    rows = [turn_matrix(heading_turns_of(g)) @ d for g in geometries for d in frame_directions]
    peak = required_pull(np.array(rows), [g for g in geometries for _ in frame_directions], f90, length)
    return (peak.reshape(len(geometries), len(frame_directions)) < hold).mean(0)


def _print_tally(name: str, tally: dict) -> None:
    a = tally["all"]
    cells = "  ".join(f"{r} {100 * a[r]['predicted']:5.1f} % (agree {100 * a[r]['agreement']:5.1f} %)"
                      for r in READINGS)
    print(f"  {name:<24} {a['episodes']:>5} ep  sim {100 * a['simulated']:5.1f} %  law: {cells}")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--peel-test", type=Path, default=REPO / "results" / "mechanics" / "peel_test.json",
                   help="peel_test.py JSON: F90 (kendall_F90_N) and the hold (hold_N)")
    p.add_argument("--open-loop", nargs="*", type=Path,
                   default=[REPO / "results" / "open_loop_full_test_sets" / f"case{c}.json" for c in (1, 2, 3)])
    p.add_argument("--blind", nargs="*", type=Path, default=[REPO / "results" / "mechanics" / "blind_policies.json"],
                   help="blind_policies.py JSONs with their episodes (none given: skip)")
    p.add_argument("--holds", default="60,80,100,120,140,160", help="holds (N) for the expected rates, "
                   "besides the measured one")
    p.add_argument("--directions", type=int, default=200, help="uniform directions per geometry")
    p.add_argument("--geometries", type=int, default=None, help="first N geometries of each test set (all)")
    p.add_argument("--heading-aware", type=int, default=600, help="fixed grasp-frame directions tried for "
                   "the best blind pull that knows the heading (0: skip)")
    p.add_argument("--grasp-frame-blind", type=Path,
                   default=REPO / "results" / "mechanics" / "blind_grasp_frame" / "blind_policies.json",
                   help="blind_policies.py JSON run with --set grasp_frame=true, to check the law against")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "open_loop_law" / "open_loop_law.json")
    args = p.parse_args(argv)
    if args.quick:
        args.directions, args.geometries, args.heading_aware = 50, 10, min(args.heading_aware, 20)

    peel = json.loads(args.peel_test.read_text())
    f90, hold = float(peel["kendall_F90_N"]), float(peel["hold_N"])
    c = threshold(f90, hold)
    length = _strip_length()
    print(f"peel law from {args.peel_test}: F90 {f90:.1f} N, hold {hold:.1f} N -> a pull peels when d.t > {c:.3f}"
          f" (level strips, uniform directions: {100 * (1 - c) / 2:.1f} %)")
    result = {"benchmark": "open_loop_law", "quick": args.quick,
              "law": {"F90_N": f90, "hold_N": hold, "c": c, "level_open_loop": (1 - c) / 2,
                      "peel_test": str(args.peel_test)},
              "episodes": {}, "expected": {}}

    print("\n== committed blind episodes: the law's verdict against the simulator")
    for path in args.open_loop:
        report = json.loads(Path(path).read_text())
        sim, dirs, geos = open_loop_episodes(report, args.geometries)
        name = f"open_loop_case{report.get('case')}"
        tally = _judge(sim, dirs, geos, f90, hold, length)
        result["episodes"][name] = {"file": str(path), **tally}
        _print_tally(name, tally)
    for path in args.blind:
        report = json.loads(Path(path).read_text())
        for name, (sim, dirs, geos) in blind_episodes(report, args.geometries).items():
            if name in result["episodes"]:
                raise SystemExit(f"{path}: {name} already read from {result['episodes'][name]['file']}")
            tally = _judge(sim, dirs, geos, f90, hold, length)
            result["episodes"][name] = {"file": str(path), **tally}
            _print_tally(name, tally)

    holds = sorted({float(h) for h in args.holds.split(",") if h.strip()} | {round(hold, 1)})
    print(f"\n== the law's expected success over {args.directions} uniform directions per geometry "
          "(steady / finite strip)")
    for case in (1, 2, 3):
        rates = expected_rates(case, holds, f90, args.directions, args.geometries, length)
        result["expected"][f"case{case}"] = rates
        cells = "  ".join(f"H {h}: OL {100 * r['open_loop']['steady']:.1f}/{100 * r['open_loop']['finite']:.1f}"
                          f" lift {100 * r['lift']['steady']:.1f}/{100 * r['lift']['finite']:.1f}"
                          for h, r in rates["holds"].items())
        print(f"  case {case} ({rates['geometries']} geometries): {cells}")
    if args.heading_aware > 0:
        from velcro_rl.envs.geometry import test_set

        count = 10 if args.quick else 100
        frame_d = uniform_hemisphere(args.heading_aware, np.random.default_rng(3))
        print(f"\n== blind but knowing the heading: {args.heading_aware} fixed grasp-frame directions, first "
              f"{count} geometries")
        result["heading_aware"] = {}
        for case in (1, 2, 3):
            rates = grasp_frame_rates(test_set(case)[:count], frame_d, f90, hold, length)
            best = int(np.argmax(rates))
            result["heading_aware"][f"case{case}"] = {"geometries": count, "best": float(rates[best]),
                                                      "best_direction": frame_d[best].tolist()}
            print(f"  case {case}: best {100 * rates[best]:.0f} % along {np.round(frame_d[best], 2).tolist()} "
                  f"(frame +x: the strip's heading)")
        if args.grasp_frame_blind is not None and args.grasp_frame_blind.exists():
            blind = json.loads(args.grasp_frame_blind.read_text())
            overrides = dict(blind.get("overrides", {}))
            if overrides.pop("grasp_frame", None) is not True:
                raise SystemExit(f"{args.grasp_frame_blind}: not a blind_policies.py run with --set grasp_frame=true")
            if overrides != peel.get("overrides", {}):  # the check needs the same mechanics as the law's F90, H
                print(f"  (no check: {args.grasp_frame_blind.name} ran with {overrides or 'the defaults'}, the peel "
                      f"test with {peel.get('overrides') or 'the defaults'})")
                measured = []
            else:
                measured = blind["directions"]
            dirs = np.array([m["direction"] for m in measured])
            for case in (2, 3):
                key = f"case{case}"
                if not measured or key not in measured[0]:
                    continue
                n = len({e["index"] for e in blind["episodes"] if e["policy"] == "ray" and e["case"] == case})
                law = grasp_frame_rates(test_set(case)[:n], dirs, f90, hold, length)
                sim = np.array([m[key] for m in measured])
                result["heading_aware"][f"{key}_check"] = {
                    "file": str(args.grasp_frame_blind), "geometries": n, "simulated_best": float(sim.max()),
                    "law_best": float(law.max()), "mean_abs_difference": float(np.abs(sim - law).mean())}
                print(f"  check on {args.grasp_frame_blind.name} ({len(dirs)} directions, case {case}, first {n}): "
                      f"simulated best {100 * sim.max():.0f} %, law best {100 * law.max():.0f} %, mean "
                      f"|difference| {100 * np.abs(sim - law).mean():.1f} points")
    result["machine"] = machine_info()
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
