"""Peel test of the velcro model: steady constant-angle peels against Kendall's law, a straight lift,
and the hold limit of the pinch.

Conventions (this benchmark only): the peel angle ``theta`` is the angle between the flap and the
surface *ahead of the peel front on the handle's side*, as in a peel-test standard: 180 = the flap
folded back over the attached part (T-peel-like), 90 = straight off the surface at the front, near 0 =
along the surface away from the attached part (lap shear). Kendall's elastic peel law for a flap of
axial stiffness ``EA`` and 90-degree peel force ``F90`` is

    F (1 - cos theta) + F^2 / (2 EA) = F90,

so an inextensible strip peels at ``F90 / (1 - cos theta)`` and a vanishing angle needs
``sqrt(2 F90 EA)``. Note that ``fidelity.py`` and ``_common.pull_direction`` measure their pulling
angle the other way round (0 = along the surface over the attached part): theta here = 180 - theirs.

Sections, all on an untilted flat strip (``Geometry()``):

* ``peel``: for each theta, a closed-loop steady peel, with the strip's end in a clamp (``--clamp-grip``,
  as in a tensile tester, so the strip and not the gripper is measured; the handle's foot does not
  touch the table, so the flap's end can run down to the surface). Every primitive the gripper moves by ``delta``
  toward the point ``B + (|G - B| + delta) u(theta)`` (``B`` the true peeling boundary, ``G`` the
  grasp point, ``u(theta) = cos(theta) (-b) + sin(theta) n``), which holds the flap at theta while
  pulling. As in a peel standard, the first ``--leader`` of the strip is peeled at 90 degrees (a
  pre-peeled leader), and the gripper's servos get a crosshead's force limit (``--clamp-force-limit``).
  The net fingertip force ``|f1 + f2|`` of every tactile sample taken while the peeled
  fraction lies in ``[--steady-from, --steady-to)`` gives the steady mean and peak; the flap angle
  actually held over that part (``flap_angle_deg``) is reported beside the commanded one: at low
  angles the front runs ahead of a 1.5 cm move and the flap lags (30 -> ~21 degrees), so the figure
  and ``kendall_force_at_flap_N`` use the angle achieved.
* ``lift``: a constant straight-up pull (+z) from the start, until success, lost hold or the limit.
* ``hold``: the same pull on unbreakable hooks: the peak net force before the hold is lost is what
  the pinch carries.

Kendall's curve is drawn with ``F90`` = the measured steady mean at 90 degrees and the model's
``EA = link_stiffness * spacing * rows``. Prints a table; the LAST stdout line is one JSON object with
(at least) ``angles_deg``, ``flap_angle_deg``, ``mean_force_N``, ``peak_force_N``, ``kendall_F90_N``, ``kendall_EA_N``,
``kendall_force_N``, ``lift_success``, ``lift_peak_N``, ``hold_N``. ``--out`` receives ``peel_test.json``
and ``peel_test.png``.

Usage::

    .venv/bin/python studies/mechanics/peel_test.py                  # ~10 s
    .venv/bin/python studies/mechanics/peel_test.py --figure docs/figures/peel_test.png
    .venv/bin/python studies/mechanics/peel_test.py --quick          # seconds, for the smoke test
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
import _common  # noqa: E402
from _common import machine_info, net_force, save_and_emit  # noqa: E402

ANGLES = (30, 45, 60, 90, 120, 150, 180)


def kendall_force(theta_deg, f90: float, ea: float) -> np.ndarray:
    """Positive root of ``F (1 - cos theta) + F^2 / (2 EA) = F90``."""
    c = 1.0 - np.cos(np.radians(np.asarray(theta_deg, float)))
    return ea * (np.sqrt(c * c + 2.0 * f90 / ea) - c)


def _make_physics(clamp: bool = False, **model_kwargs):
    """A reset flat-strip environment; ``clamp``: the handle's foot no longer touches the table, so
    the clamp can run the flap's end down to the surface (a 180-degree peel lays the flap flat)."""
    from velcro_rl.envs import Geometry, load

    env = load(Geometry(), privileged=True, **model_kwargs)
    env.reset()
    if clamp:
        model = env.physics.model.ptr
        foot = model.geom("handle_foot").id
        model.geom_contype[foot] = model.geom_conaffinity[foot] = 0
    return env


def _move(physics, displacement, nsteps: int) -> np.ndarray:
    physics.begin_move(np.asarray(displacement, float), nsteps)
    physics.step(nsteps)
    return net_force(physics.tactile_samples)


def _status(physics) -> str | None:
    if physics.diverged:
        return "diverged"
    if not physics.hooks_attached().any():
        return "success"
    if not physics.holding():
        return "lost_hold"
    return None


def steady_peel(theta_deg: float, delta: float, nsteps: int, max_primitives: int, steady: tuple[float, float],
                clamp: bool = True, leader: float = 0.0, **model_kwargs) -> dict:
    """One closed-loop peel at ``theta_deg`` (module docstring); forces while ``steady[0] <= eta < steady[1]``."""
    env = _make_physics(clamp, **model_kwargs)
    ph = env.physics
    th = np.radians(theta_deg)
    steady_forces, steady_angles, all_peaks = [], [], []
    outcome, primitives = "time_limit", 0
    for primitives in range(1, max_primitives + 1):
        point, normal, toward_attached = ph.peeling_boundary()
        grip = ph.gripper_position()
        angle = th if ph.peeled_fraction() >= leader else np.pi / 2
        u = np.cos(angle) * -toward_attached + np.sin(angle) * normal
        target = point + (np.linalg.norm(grip - point) + delta) * u
        step = target - grip
        eta = ph.peeled_fraction()
        forces = _move(ph, delta * step / max(np.linalg.norm(step), 1e-9), nsteps)
        all_peaks.append(float(forces.max()) if forces.size else 0.0)
        if steady[0] <= eta < steady[1]:
            steady_forces.append(forces)
            steady_angles.append(flap_angle(ph))
        outcome = _status(ph) or outcome
        if outcome != "time_limit":
            break
    samples = np.concatenate(steady_forces) if steady_forces else np.zeros(0)
    return {"theta_deg": float(theta_deg), "outcome": outcome, "primitives": primitives,
            "peeled_fraction": float(ph.peeled_fraction()), "steady_samples": int(samples.size),
            "mean_force_N": float(samples.mean()) if samples.size else None,
            "peak_force_N": float(samples.max()) if samples.size else None,
            "p90_force_N": float(np.percentile(samples, 90)) if samples.size else None,
            "peak_force_all_N": float(max(all_peaks)) if all_peaks else 0.0,
            "flap_angle_deg": float(np.mean(steady_angles)) if steady_angles else None}


def flap_angle(physics) -> float:
    """The flap's angle now (deg, this module's convention): the line from the true peeling boundary to
    the grasp point, against the surface ahead of the front on the handle's side."""
    point, normal, toward_attached = physics.peeling_boundary()
    flap = physics.gripper_position() - point
    angle = float(np.degrees(np.arctan2(flap @ normal, -(flap @ toward_attached))))
    return angle + 360.0 if angle < -90.0 else angle  # a flap just under the surface plane at 180 is 180, not -180


def straight_pull(direction, delta: float, nsteps: int, max_primitives: int, **model_kwargs) -> dict:
    """A constant pull along ``direction`` from the start (world frame) until it ends."""
    env = _make_physics(**model_kwargs)
    ph = env.physics
    peak, outcome, primitives = 0.0, "time_limit", 0
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    for primitives in range(1, max_primitives + 1):
        forces = _move(ph, delta * direction, nsteps)
        peak = max(peak, float(forces.max()) if forces.size else 0.0)
        outcome = _status(ph) or outcome
        if outcome != "time_limit":
            break
    return {"outcome": outcome, "primitives": primitives, "peak_force_N": peak,
            "peeled_fraction": float(ph.peeled_fraction()),
            "gripper_rise_m": float(ph.gripper_position()[2] - ph.peeling_boundary()[0][2])}


def _plot(angles, means, peaks, f90, ea, lift, hold, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    grid = np.linspace(10, 180, 200)
    if f90:
        ax.plot(grid, kendall_force(grid, f90, ea), "k-", lw=1.2,
                label=f"Kendall, F90 = {f90:.1f} N, EA = {ea / 1e3:.1f} kN")
    ok = [m is not None for m in means]
    a = np.asarray(angles, float)[ok]  # the flap angles achieved (the steering lags at low angles)
    ax.plot(a, np.asarray(means, dtype=float)[ok], "o", color="tab:blue", label="steady mean")
    ax.plot(a, np.asarray(peaks, dtype=float)[ok], "^", color="tab:orange", mfc="none", label="steady peak")
    ax.axhline(hold, color="tab:red", ls="--", lw=1, label=f"hold (unbreakable hooks) {hold:.0f} N")
    ax.plot([0], [lift["peak_force_N"]], "x", color="tab:red", ms=9,
            label=f"straight lift: {lift['outcome'].replace('_', ' ')}, peak {lift['peak_force_N']:.0f} N")
    ax.set_xlim(-5, 185)
    shown = [v for v in list(peaks) + [hold, lift["peak_force_N"]] if v is not None]
    ax.set_ylim(0, 1.4 * max(shown))
    ax.set_xlabel("flap angle theta achieved (deg; 180 = folded back over the attached part)")
    ax.set_ylabel("net fingertip force (N)")
    ax.set_title("peel test, flat strip")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--angles", default=",".join(str(a) for a in ANGLES), help="deg, comma-separated")
    p.add_argument("--max-primitives", type=int, default=300)
    p.add_argument("--clamp-grip", type=float, default=400.0,
                   help="N per finger for the constant-angle peels: a clamp, as a tensile tester's jaws, so the "
                        "strip, not the pinch, is measured; the handle's foot is also lifted off the table "
                        "(0: the task's grip and foot) [400]")
    p.add_argument("--clamp-force-limit", type=float, default=3000.0,
                   help="N: the gripper servos' force limit for the constant-angle peels. A tensile tester's "
                        "crosshead does not stall; the task's 300 N arm stalls under a 30-degree peel (mean "
                        "~250 N plus the first column's onset), and its release then snaps the stiff strip "
                        "[3000]")
    p.add_argument("--leader", type=float, default=0.1,
                   help="peeled fraction first peeled at 90 degrees, as a peel standard's pre-peeled leader: a "
                        "30-degree pull on an unpeeled strip loads the first columns in shear [0.1]")
    p.add_argument("--steady-from", type=float, default=0.2, help="peeled fraction where the steady part starts")
    p.add_argument("--steady-to", type=float, default=0.8, help="peeled fraction where it ends")
    p.add_argument("--out", type=Path, default=_common.REPO / "benchmarks" / "out" / "peel_test")
    p.add_argument("--figure", type=Path, default=None, help="also write the PNG here (e.g. docs/figures)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    _common.add_overrides_argument(p)
    args = p.parse_args(argv)
    args.angles = [float(a) for a in args.angles.split(",") if a.strip()]
    if args.quick:
        args.angles, args.max_primitives = [90.0], 4
        args.steady_from = 0.0
    args.overrides = _common.parse_overrides(args.set)
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    from velcro_rl.envs import ModelParams, TaskParams

    machine = machine_info()
    start = time.perf_counter()
    task = TaskParams(**{k: v for k, v in args.overrides.items() if k in TaskParams.__dataclass_fields__})
    model = ModelParams(**{k: v for k, v in args.overrides.items() if k in ModelParams.__dataclass_fields__})
    delta, nsteps = task.delta, task.steps_per_action
    ea = model.link_stiffness * model.spacing * model.rows
    kw = dict(args.overrides)

    runs = []
    clamp = ({**kw, "grip_force": args.clamp_grip, "gripper_force_limit": args.clamp_force_limit}
             if args.clamp_grip > 0 else kw)
    for theta in args.angles:
        r = steady_peel(theta, delta, nsteps, args.max_primitives, (args.steady_from, args.steady_to),
                        clamp=args.clamp_grip > 0, leader=args.leader, **clamp)
        runs.append(r)
        mean = "-" if r["mean_force_N"] is None else f"{r['mean_force_N']:6.1f}"
        peak = "-" if r["peak_force_N"] is None else f"{r['peak_force_N']:6.1f}"
        angle = "-" if r["flap_angle_deg"] is None else f"{r['flap_angle_deg']:5.1f}"
        print(f"theta {theta:5.0f}: {r['outcome']:10s} in {r['primitives']:3d} primitives, peeled "
              f"{r['peeled_fraction']:.2f}, steady mean {mean} N, peak {peak} N ({r['steady_samples']} samples), "
              f"flap {angle} deg",
              flush=True)
    lift_max = args.max_primitives if not args.quick else 4
    lift = straight_pull((0, 0, 1), delta, nsteps, lift_max, **kw)
    print(f"lift (+z from the start): {lift['outcome']} after {lift['primitives']} primitives, peak "
          f"{lift['peak_force_N']:.1f} N, peeled {lift['peeled_fraction']:.2f}", flush=True)
    unbreakable = {**kw, "hook_break_length": 10.0, "hook_shear_break_length": 10.0}
    hold = straight_pull((0, 0, 1), delta, nsteps, lift_max, **unbreakable)
    print(f"hold (+z on unbreakable hooks): {hold['outcome']} after {hold['primitives']} primitives, peak "
          f"{hold['peak_force_N']:.1f} N", flush=True)

    means = [r["mean_force_N"] for r in runs]
    peaks = [r["peak_force_N"] for r in runs]
    f90 = next((r["mean_force_N"] for r in runs if r["theta_deg"] == 90.0), None)
    kendall = [float(kendall_force(t, f90, ea)) if f90 else None for t in args.angles]
    achieved = [r["flap_angle_deg"] if r["flap_angle_deg"] is not None else r["theta_deg"] for r in runs]
    kendall_achieved = [float(kendall_force(t, f90, ea)) if f90 else None for t in achieved]
    valid = [m for m in means if m is not None]
    monotone = len(valid) == len(means) and all(a > b for a, b in zip(means, means[1:]))
    f30 = next((r["mean_force_N"] for r in runs if r["theta_deg"] == 30.0), None)
    result = {
        "benchmark": "peel_test", "quick": args.quick, "overrides": args.overrides,
        "angles_deg": args.angles, "mean_force_N": means, "peak_force_N": peaks,
        "flap_angle_deg": [r["flap_angle_deg"] for r in runs],
        "p90_force_N": [r["p90_force_N"] for r in runs], "outcomes": [r["outcome"] for r in runs],
        "primitives": [r["primitives"] for r in runs],
        "kendall_F90_N": f90, "kendall_EA_N": ea, "kendall_force_N": kendall,
        "kendall_force_at_flap_N": kendall_achieved,
        "mean_falls_monotonically": monotone,
        "F30_over_F90": (f30 / f90) if (f30 and f90) else None,
        "lift_success": lift["outcome"] == "success", "lift_outcome": lift["outcome"],
        "lift_peak_N": lift["peak_force_N"], "lift_peeled_fraction": lift["peeled_fraction"],
        "hold_N": hold["peak_force_N"], "hold_outcome": hold["outcome"],
        "lift_peak_over_hold": lift["peak_force_N"] / hold["peak_force_N"] if hold["peak_force_N"] else None,
        "params": {"link_stiffness": model.link_stiffness, "hook_stiffness": model.hook_stiffness,
                   "hook_shear_stiffness": model.hook_shear_stiffness, "hook_break_length": model.hook_break_length,
                   "hook_shear_break_length": model.hook_shear_break_length, "grip_force": model.grip_force,
                   "pad_friction": model.pad_friction, "delta": delta},
        "machine": machine, "wall_s": round(time.perf_counter() - start, 1),
    }
    for path in {args.out / "peel_test.png", *([args.figure] if args.figure else [])}:
        _plot(achieved, means, peaks, f90, ea, lift, hold["peak_force_N"], path)
    print(f"Kendall F90 {f90} N, EA {ea:.0f} N; monotone {monotone}; F30/F90 {result['F30_over_F90']}; "
          f"lift peak / hold {result['lift_peak_over_hold']}")
    return save_and_emit(args.out / "peel_test.json", result, runs=runs, lift=lift, hold=hold)


if __name__ == "__main__":
    main()
