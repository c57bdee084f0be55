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

On a cylinder the tangent turns along the strip, so the script reports two readings of the law: at
the handle (the pull must start a peel) and along the whole strip (``d . t(s) > c`` at every column,
as on a flat strip at each front position); neither accounts for a flap that wraps over the crest.

Parts (all without simulation; F90 and H come from ``benchmarks/peel_test.py``'s JSON):

* ``episodes``: every committed blind episode (the open-loop evaluations, whose directions are drawn
  again from their seeds as in ``open_loop_cone.py``; the lift and the 26 fixed directions of
  ``blind_policies.py``): the law's verdict against the simulator's outcome, with the agreement.
* ``expected``: the law's expected success of the paper's open loop and of the lift on the test sets,
  over ``--directions`` uniform directions per geometry, for each hold in ``--holds`` (what a change
  of the pinch would do to those rates, before any simulation).

Usage::

    .venv/bin/python benchmarks/open_loop_law.py
    .venv/bin/python benchmarks/open_loop_law.py --peel-test outputs/peel/peel_test.json \
        --open-loop outputs/ol/open_loop_case2.json --blind none

The LAST stdout line is JSON: ``law`` (F90, H, c), ``episodes`` (per source: episodes, simulated and
predicted success, agreement) and ``expected`` (per case and hold).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, machine_info, save_and_emit  # noqa: E402
from open_loop_cone import episode_direction  # noqa: E402

STRIP_SAMPLES = 37
"""Points along the strip where the cylinder's tangent is checked (its 36 columns and the handle end)."""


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


def strip_frames(geometry, strip_length: float) -> tuple[np.ndarray, np.ndarray]:
    """Tangents and normals ``[STRIP_SAMPLES, 3]`` (world) from the handle end to the strip's far end."""
    s = np.linspace(0.0, strip_length, STRIP_SAMPLES)
    _, tangent, normal = _geometry(geometry).surface_frame(s, np.zeros_like(s))
    return tangent, normal


def law_verdicts(directions: np.ndarray, tangent: np.ndarray, normal: np.ndarray, c: float) -> dict:
    """The law's verdicts for pulls ``directions [..., 3]`` on one strip: ``handle`` and ``strip``."""
    d_t = directions @ tangent.T  # [..., samples]
    leaves = directions @ normal[0] > 0.0
    return {"handle": (d_t[..., 0] > c) & leaves, "strip": (d_t > c).all(-1) & leaves}


def _strip_length() -> float:
    from velcro_rl.envs.model import ModelParams

    return float(ModelParams().strip_length)


def _tally(rows: list[tuple[bool, bool, bool, str]]) -> dict:
    """``rows``: (simulated success, law at the handle, law along the strip, surface kind)."""
    out = {}
    groups = {"all": rows, **{kind: [r for r in rows if r[3] == kind] for kind in sorted({r[3] for r in rows})}}
    for name, group in groups.items():
        if not group:
            continue
        sim = np.array([r[0] for r in group])
        entry = {"episodes": len(group), "simulated": float(sim.mean())}
        for k, reading in ((1, "handle"), (2, "strip")):
            law = np.array([r[k] for r in group])
            entry[reading] = {"predicted": float(law.mean()), "agreement": float((law == sim).mean()),
                              "peeled_against_law": int((sim & ~law).sum()),
                              "failed_against_law": int((~sim & law).sum())}
        out[name] = entry
    return out


def open_loop_rows(report: dict, c: float, length: float, limit: int | None = None) -> list:
    """Law against simulation for each episode (the first ``limit``) of an open-loop evaluation report."""
    if report.get("agent") != "open_loop":
        raise SystemExit(f"not an open-loop evaluation (agent={report.get('agent')!r})")
    rows = []
    for episode in report["episodes"][:limit]:
        direction = episode_direction(int(report["seed"]) + int(episode["index"]))
        tangent, normal = strip_frames(episode["geometry"], length)
        verdict = law_verdicts(direction, tangent, normal, c)
        rows.append((bool(episode["success"]), bool(verdict["handle"]), bool(verdict["strip"]),
                     episode["geometry"]["kind"]))
    return rows


def blind_rows(report: dict, c: float, length: float, limit: int | None = None) -> dict[str, list]:
    """Law against simulation for ``blind_policies.py``'s lift and fixed-direction episodes (the first
    ``limit`` of each policy and case)."""
    from velcro_rl.envs.geometry import test_set

    sets = {}
    out: dict[str, list] = {}
    for episode in report["episodes"]:
        case = int(episode["case"])
        key = f"{'lift' if episode['policy'] == 'lift' else 'fixed_directions'}_case{case}"
        if limit is not None and len(out.get(key, ())) >= limit:
            continue
        geometry = sets.setdefault(case, test_set(case))[int(episode["index"])]
        direction = np.array([0.0, 0.0, 1.0]) if episode["policy"] == "lift" else np.asarray(episode["direction"])
        tangent, normal = strip_frames(geometry, length)
        verdict = law_verdicts(direction, tangent, normal, c)
        out.setdefault(key, []).append((episode["outcome"] == "success", bool(verdict["handle"]),
                                        bool(verdict["strip"]), geometry.kind))
    return out


def uniform_hemisphere(count: int, rng: np.random.Generator) -> np.ndarray:
    """``[count, 3]`` directions uniform on the upper hemisphere (as ``OpenLoop`` draws them)."""
    v = rng.normal(size=(count, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def expected_rates(case: int, holds: list[float], f90: float, directions: int, geometries: int | None,
                   length: float, seed: int = 0) -> dict:
    """The law's expected open-loop and lift success on test case ``case`` for each hold."""
    from velcro_rl.envs.geometry import test_set

    geos = test_set(case)[:geometries]
    d = uniform_hemisphere(directions, np.random.default_rng(seed))
    lift = np.array([0.0, 0.0, 1.0])
    frames = [strip_frames(g, length) for g in geos]
    out = {}
    for hold in holds:
        c = threshold(f90, hold)
        ol = {"handle": 0.0, "strip": 0.0}
        lf = {"handle": 0.0, "strip": 0.0}
        for tangent, normal in frames:
            v = law_verdicts(d, tangent, normal, c)
            w = law_verdicts(lift, tangent, normal, c)
            for reading in ol:
                ol[reading] += float(v[reading].mean()) / len(frames)
                lf[reading] += float(w[reading]) / len(frames)
        out[f"{hold:g}"] = {"c": c, "open_loop": ol, "lift": lf}
    return {"geometries": len(geos), "directions": directions, "holds": out}


def _print_tally(name: str, tally: dict) -> None:
    a = tally["all"]
    print(f"  {name:<24} {a['episodes']:>5} ep  sim {100 * a['simulated']:5.1f} %  law(handle) "
          f"{100 * a['handle']['predicted']:5.1f} % agree {100 * a['handle']['agreement']:5.1f} %  law(strip) "
          f"{100 * a['strip']['predicted']:5.1f} % agree {100 * a['strip']['agreement']:5.1f} %")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--peel-test", type=Path, default=REPO / "results" / "mechanics" / "peel_test.json",
                   help="peel_test.py JSON: F90 (kendall_F90_N) and the hold (hold_N)")
    p.add_argument("--open-loop", nargs="*", type=Path,
                   default=[REPO / "results" / "open_loop_full_test_sets" / f"case{c}.json" for c in (1, 2, 3)])
    p.add_argument("--blind", type=Path, default=REPO / "results" / "mechanics" / "blind_policies.json",
                   help="blind_policies.py JSON with its episodes ('none' to skip)")
    p.add_argument("--holds", default="60,80,100,120,140,160", help="holds (N) for the expected rates, "
                   "besides the measured one")
    p.add_argument("--directions", type=int, default=1000, help="uniform directions per geometry")
    p.add_argument("--geometries", type=int, default=None, help="first N geometries of each test set (all)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "open_loop_law" / "open_loop_law.json")
    args = p.parse_args(argv)
    if args.quick:
        args.directions, args.geometries = 50, 10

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
        rows = open_loop_rows(report, c, length, args.geometries)
        name = f"open_loop_case{report.get('case')}"
        tally = _tally(rows)
        result["episodes"][name] = {"file": str(path), **tally}
        _print_tally(name, tally)
    if str(args.blind) != "none":
        report = json.loads(Path(args.blind).read_text())
        for name, rows in blind_rows(report, c, length, args.geometries).items():
            tally = _tally(rows)
            result["episodes"][name] = {"file": str(args.blind), **tally}
            _print_tally(name, tally)

    holds = sorted({float(h) for h in args.holds.split(",") if h.strip()} | {round(hold, 1)})
    print(f"\n== the law's expected success over {args.directions} uniform directions per geometry")
    for case in (1, 2, 3):
        rates = expected_rates(case, holds, f90, args.directions, args.geometries, length)
        result["expected"][f"case{case}"] = rates
        cells = "  ".join(f"H {h}: OL {100 * r['open_loop']['handle']:.1f}"
                          + (f"-{100 * r['open_loop']['strip']:.1f}" if case == 3 else "")
                          + f" lift {100 * r['lift']['handle']:.1f}" for h, r in rates["holds"].items())
        print(f"  case {case} ({rates['geometries']} geometries): {cells}")
    result["machine"] = machine_info()
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
