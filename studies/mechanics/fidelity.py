"""Behavioural fidelity of the velcro simulator against the paper (REFERENCE.md, paper Fig. 2 and Fig. 4).

Sections (``--only`` selects a comma-separated subset; all by default):

* ``baselines``: GeomGreedy (privileged) and OpenLoop(seed=0) on the first ``--episodes`` geometries of
  test cases 1, 2, 3: success rate eta, mean finish time t_f over successes (actions), mean return G
  (hooks broken), the 5-bin peeled-fraction histogram (fraction of episodes in 0-20, 20-40, 40-60, 60-80,
  80-100 %), and the counts of each outcome (an episode that runs past ``--episode-timeout`` wall seconds
  is abandoned and counted as ``timeout``, with a warning); ``baselines.png`` = 100 %-stacked bars like the paper's.
  The paper: GeomGreedy 100 % on all cases; open loop 36 / 21 / 10 %.
* ``void`` (paper Fig. 2, "tactile void"): on an untilted flat strip, for pre-peeled fractions eta =
  0, 0.1, ..., 0.9 (the first round(eta * 36) columns detached, see ``_common.pre_peel``) and pulling
  angles theta (``_common`` module docstring: 0 = along the surface over the strip, 90 = straight up, 180 =
  along the surface away from it), one still primitive (settle, gives the rest force) then a straight pull
  of ``--void-primitives`` primitives; the map holds the peak net fingertip force |f1 + f2| over the pull.
  A direction is "weak" when that peak is under ``--weak-threshold`` N (default: the multi-step stop
  rule's ``DEFAULT_FORCE_THRESHOLD`` in velcro_rl/envs/transforms.py, read from the source; a table also
  gives 5, 10, 15, 20 N) -- also reported against 20 % of the map's
  maximum, as the peak above a reference pull with every hook detached (``peak - ref < threshold``: what
  the handle alone feels -- weight, the foot sliding on or leaving the table -- is not strip feedback),
  and with the 90th percentile of the pull's samples instead of the peak (robust to single-sample
  spikes). For the simulator to show the paper's void, the weak share must grow with eta.
  Pre-peel check: hooks broken while settling (must be 0), and how far the peeled nodes lift off the
  surface during the theta = 90 pull (they must move: a peeled part glued in place would not).
* ``cone`` (paper Fig. 4, "peeling cone"): straight pulls at angle theta from the grasp point until
  success, lost hold, divergence or ``max_actions`` primitives, on a flat table and on cylinders of radius
  0.6, 0.9, 1.2 m (untilted, so theta is measured against the strip's tangent and normal at the handle);
  ``cone.png`` = cross sections with the gripper paths, green = success, red = failure.
* ``ambiguity``: from pre-peeled states (eta = 0, 0.2, 0.5, 0.8), the peak net force of "peeling" pulls
  (theta = 30, 45, 60, 90) against "wrong" pulls (sideways +-y, down -z, along the surface over the
  strip theta = 0, back along the surface theta = 180), ``--ambiguity-primitives`` (3) primitives each from the
  same fresh state; medians and maxima of both distributions (and hooks broken). The paper: pulling a wrong
  way feels much like peeling.

Prints human-readable tables; the LAST stdout line is one JSON object with every headline figure.
Files in ``--out``: ``fidelity.json`` (everything, incl. per-episode rows), PNG figures.

Usage::

    .venv/bin/python studies/mechanics/fidelity.py --episodes 20
    .venv/bin/python studies/mechanics/fidelity.py --only void,ambiguity
    .venv/bin/python studies/mechanics/fidelity.py --quick          # seconds, for the smoke test
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import signal
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
import _common  # noqa: E402
from _common import machine_info, pre_peel, primitive, pull_direction, straight_pull  # noqa: E402

SECTIONS = ("baselines", "void", "cone", "ambiguity")
THRESHOLD_SWEEP = (5.0, 10.0, 15.0, 20.0)
BIN_LABELS = ("0-20", "20-40", "40-60", "60-80", "80-100")
OUTCOMES = ("success", "lost_hold", "time_limit", "diverged", "grasp_failed", "timeout")


def _tqdm(iterable=None, **kwargs):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    return tqdm(iterable, file=sys.stderr, dynamic_ncols=True, mininterval=2.0, **kwargs)


def _histogram(fractions) -> list[float]:
    """Fraction of episodes per 20 % bin of the final peeled fraction (100 % falls in the last bin)."""
    f = np.clip(np.asarray(fractions, float), 0.0, 1.0)
    if f.size == 0:
        return [0.0] * 5
    bins = np.minimum((f * 5 + 1e-9).astype(int), 4)
    return (np.bincount(bins, minlength=5) / f.size).tolist()


class EpisodeTimeout(Exception):
    """Raised by the watchdog inside an episode that ran past ``--episode-timeout`` seconds of wall time."""


class _Watchdog:
    """``with _Watchdog(seconds):`` raises :class:`EpisodeTimeout` in the main thread once ``seconds`` of
    wall time have passed (SIGALRM; a no-op where it is unavailable or ``seconds`` <= 0)."""

    def __init__(self, seconds: float):
        self.seconds = seconds if hasattr(signal, "setitimer") else 0

    def _fire(self, signum, frame):
        raise EpisodeTimeout(f"episode exceeded {self.seconds:g} s")

    def __enter__(self):
        if self.seconds > 0:
            self._previous = signal.signal(signal.SIGALRM, self._fire)
            signal.setitimer(signal.ITIMER_REAL, self.seconds)
        return self

    def __exit__(self, *exc):
        if self.seconds > 0:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._previous)
        return False


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---------------------------------------------------------------------------------------------- baselines
def run_baselines(args, out: Path) -> dict:
    from velcro_rl.baselines import GeomGreedy, OpenLoop
    from velcro_rl.envs import load, spec, test_set

    policies = {"geom_greedy": lambda: GeomGreedy(), "open_loop": lambda: OpenLoop(seed=0)}
    extra = dict(args.overrides, **({} if args.max_actions is None else {"max_actions": args.max_actions}))
    summary, rows = {}, []
    total = len(args.cases) * len(policies) * args.episodes
    bar = _tqdm(total=total, desc="baselines")
    for case in args.cases:
        geoms = test_set(case)[: args.episodes]
        for name, make_policy in policies.items():
            it = iter(geoms)
            env = load(lambda rng, it=it: next(it), privileged=True, **extra)
            policy = make_policy()
            episodes = []
            for index in range(len(geoms)):
                start = time.perf_counter()
                row = {"case": case, "policy": name, "index": index}
                try:
                    ts = env.reset()
                except RuntimeError as error:  # the grasp failed
                    row.update(outcome="grasp_failed", actions=0, ret=0.0, peeled=0.0, error=str(error))
                    episodes.append(row)
                    bar.update(1)
                    continue
                ret, actions = 0.0, 0
                try:
                    with _Watchdog(args.episode_timeout):
                        while not ts.last():
                            ts = env.step(policy(ts))
                            ret += float(ts.reward or 0.0)
                            actions += 1
                    outcome = spec.Outcome(env.task.outcome).name.lower()
                except EpisodeTimeout:
                    # Recorded, reported, and the benchmark goes on (the next reset rebuilds the state).
                    outcome = "timeout"
                    ph = env.physics
                    row.update(timeout_detail={"actions": actions, "ncon": int(ph.data.ncon),
                                               "nefc": int(ph.data.nefc), "peeled": float(ph.peeled_fraction()),
                                               "gripper": ph.gripper_position().round(4).tolist()})
                    print(f"\nWARNING: case {case} {name} episode {index} timed out after {actions} actions "
                          f"({row['timeout_detail']}); geometry {env.task.geometry}", flush=True)
                    ts = ts._replace(observation={spec.STATUS: np.array([0, 0, 0, ph.peeled_fraction()])})
                row.update(outcome=outcome, actions=actions, ret=ret,
                           peeled=float(ts.observation[spec.STATUS][spec.STATUS_PEELED]),
                           wall_s=round(time.perf_counter() - start, 3), geometry=str(env.task.geometry))
                episodes.append(row)
                bar.update(1)
                bar.set_postfix(case=case, policy=name, last=outcome)
            rows.extend(episodes)
            success = [e for e in episodes if e["outcome"] == "success"]
            stats = {
                "episodes": len(episodes),
                "eta": len(success) / max(1, len(episodes)),
                "t_f": float(np.mean([e["actions"] for e in success])) if success else None,
                "G": float(np.mean([e["ret"] for e in episodes])) if episodes else None,
                "hist": _histogram([e["peeled"] for e in episodes]),
                "counts": {o: sum(e["outcome"] == o for e in episodes) for o in OUTCOMES},
                "mean_peeled": float(np.mean([e["peeled"] for e in episodes])) if episodes else None,
                "mean_wall_s": float(np.mean([e.get("wall_s", 0.0) for e in episodes])) if episodes else None,
            }
            summary.setdefault(name, {})[f"case{case}"] = stats
            env.close()
    if hasattr(bar, "close"):
        bar.close()

    print("\n== baselines (paper: geom-greedy 100/100/100 %, t_f 49.5/52.7/61.8, G 216; "
          "open loop 36/21/10 %, t_f 144/160/173, G 79/51/29)")
    print(f"{'policy':12s} {'case':5s} {'n':>4s} {'eta':>6s} {'t_f':>6s} {'G':>6s}  hist % (0-20..80-100)"
          f"          lost  limit  div  grasp  timeout")
    for name, per_case in summary.items():
        for case, s in per_case.items():
            t_f = f"{s['t_f']:.1f}" if s["t_f"] is not None else "-"
            hist = " ".join(f"{100 * h:4.0f}" for h in s["hist"])
            c = s["counts"]
            print(f"{name:12s} {case:5s} {s['episodes']:4d} {100 * s['eta']:5.0f}% {t_f:>6s} {s['G']:6.1f}  {hist}"
                  f"   {c['lost_hold']:5d} {c['time_limit']:6d} {c['diverged']:4d} {c['grasp_failed']:6d}"
                  f" {c['timeout']:8d}")
    _plot_baselines(summary, out / "baselines.png")
    return {"summary": summary, "episodes": rows}


def _plot_baselines(summary: dict, path: Path) -> None:
    plt = _pyplot()
    labels, hists = [], []
    for name, per_case in summary.items():
        for case, s in per_case.items():
            labels.append(f"{name}\n{case}")
            hists.append(s["hist"])
    if not hists:
        return
    hists = np.asarray(hists) * 100
    fig, ax = plt.subplots(figsize=(1.2 * len(labels) + 2, 4))
    colours = plt.cm.RdYlGn(np.linspace(0.05, 0.95, 5))
    bottom = np.zeros(len(labels))
    for b in range(5):
        ax.bar(labels, hists[:, b], bottom=bottom, color=colours[b], label=f"{BIN_LABELS[b]} %")
        bottom += hists[:, b]
    ax.set_ylabel("episodes (%)")
    ax.set_title("final peeled fraction")
    ax.legend(title="peeled", bbox_to_anchor=(1.01, 1), loc="upper left", fontsize=8)
    ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- void map
def _fresh_state(env, columns: int) -> dict:
    """Reset, grasp, pre-peel ``columns`` columns, then one still primitive (the rest state)."""
    env.reset()
    ph = env.physics
    pre_peel(ph, columns)
    return primitive(ph, np.zeros(3), env.task.params.steps_per_action)


def run_void(args, out: Path) -> dict:
    from velcro_rl.envs import Geometry, load

    env = load(Geometry("flat"), **args.overrides)
    ph = env.physics
    params = env.task.params
    n_columns = ph.params.columns
    etas, thetas = args.void_etas, args.thetas
    peak = np.full((len(etas), len(thetas)), np.nan)
    p90 = np.full((len(etas), len(thetas)), np.nan)
    broken = np.zeros((len(etas), len(thetas)), int)
    held = np.ones((len(etas), len(thetas)), bool)
    rest_force = np.zeros(len(etas))
    settle_broken = np.zeros(len(etas), int)
    lift = np.full(len(etas), np.nan)
    bar = _tqdm(total=(len(etas) + 1) * len(thetas), desc="void")
    for i, eta in enumerate(etas):
        columns = int(round(eta * n_columns))
        for j, theta in enumerate(thetas):
            settle = _fresh_state(env, columns)
            rest_force[i] = max(rest_force[i], settle["peak_force"])
            settle_broken[i] = max(settle_broken[i], settle["broken"])
            peeled_nodes = columns * ph.params.rows
            before = ph.strip.positions[:peeled_nodes].copy()
            r = straight_pull(ph, pull_direction(theta), params.delta, params.steps_per_action, args.void_primitives)
            peak[i, j] = r["peak_force"]
            p90[i, j] = r["p90_force"]
            broken[i, j] = r["broken"]
            held[i, j] = r["outcome"] not in ("lost_hold", "diverged")
            if peeled_nodes and abs(theta - 90) < 1e-9:
                normals = ph.strip.normals[:peeled_nodes]
                lift[i] = float(np.max(np.einsum("ij,ij->i", ph.strip.positions[:peeled_nodes] - before, normals)))
            bar.update(1)
    # Reference: the same pulls with every hook detached (what the handle and gripper alone feel: its
    # weight, the foot leaving or sliding on the table, accelerations). Force above it is the strip's.
    ref_peak, ref_p90 = np.zeros(len(thetas)), np.zeros(len(thetas))
    for j, theta in enumerate(thetas):
        _fresh_state(env, n_columns)
        r = straight_pull(ph, pull_direction(theta), params.delta, params.steps_per_action, args.void_primitives)
        ref_peak[j], ref_p90[j] = r["peak_force"], r["p90_force"]
        bar.update(1)
    if hasattr(bar, "close"):
        bar.close()
    env.close()
    finite_max = float(np.nanmax(peak)) if np.isfinite(peak).any() else 0.0
    weak_abs = (peak < args.weak_threshold).mean(1)
    weak_rel = (peak < 0.2 * finite_max).mean(1)
    weak_excess = (peak - ref_peak[None, :] < args.weak_threshold).mean(1)
    weak_p90 = (p90 < args.weak_threshold).mean(1)
    trend = _trend(etas, weak_abs)
    trends = {"abs": trend, "rel20": _trend(etas, weak_rel), "excess": _trend(etas, weak_excess),
              "p90": _trend(etas, weak_p90)}

    print(f"\n== tactile void: peak |f1+f2| (N) over a {args.void_primitives}-primitive straight pull, "
          f"flat strip, rows eta, columns theta (deg)")
    print("eta  " + " ".join(f"{t:6.0f}" for t in thetas)
          + "   weak<{:.0f}N  weak<20%max  rest N  settle-broken  lift@90 mm"
          .format(args.weak_threshold))
    for i, eta in enumerate(etas):
        cells = " ".join(f"{v:6.1f}" for v in peak[i])
        lifted = f"{1000 * lift[i]:.1f}" if np.isfinite(lift[i]) else "-"
        print(f"{eta:.1f}  {cells}   {100 * weak_abs[i]:8.0f}% {100 * weak_rel[i]:10.0f}%  {rest_force[i]:6.2f}"
              f"  {settle_broken[i]:13d}  {lifted:>9s}")
    print("ref  " + " ".join(f"{v:6.1f}" for v in ref_peak) + "   (all hooks detached: handle and gripper alone)")
    print(f"map max {finite_max:.1f} N. Weak share per eta (must grow with eta for the paper's tactile void):")
    print(f"{'eta':4s} {'peak<thr':>9s} {'peak<20%max':>12s} {'peak-ref<thr':>13s} {'p90<thr':>8s}   (thr = "
          f"{args.weak_threshold:g} N)")
    for i, eta in enumerate(etas):
        print(f"{eta:.1f}  {100 * weak_abs[i]:8.0f}% {100 * weak_rel[i]:11.0f}% {100 * weak_excess[i]:12.0f}% "
              f"{100 * weak_p90[i]:7.0f}%")
    print("trend (Spearman rho of the weak share against eta, last - first): " +
          ", ".join(f"{k} rho {t['spearman']} change {t['change']}" for k, t in trends.items()))
    sweep = {}
    for thr in THRESHOLD_SWEEP:
        sweep[f"{thr:g}"] = {"peak": (peak < thr).mean(1), "p90": (p90 < thr).mean(1),
                             "peak_minus_ref": (peak - ref_peak[None, :] < thr).mean(1)}
    print("weak share (%) per eta at other thresholds, peak / p90 / peak-ref:")
    print("eta  " + " ".join(f"{f'<{thr:g} N':>14s}" for thr in THRESHOLD_SWEEP))
    for i, eta in enumerate(etas):
        print(f"{eta:.1f}  " + " ".join(
            f"{100 * sweep[f'{t:g}']['peak'][i]:4.0f}/{100 * sweep[f'{t:g}']['p90'][i]:3.0f}/"
            f"{100 * sweep[f'{t:g}']['peak_minus_ref'][i]:3.0f}".rjust(14) for t in THRESHOLD_SWEEP))
    print("p90 of the net force over the pull's samples (N), robust to single-sample spikes:")
    for i, eta in enumerate(etas):
        print(f"{eta:.1f}  " + " ".join(f"{v:6.1f}" for v in p90[i]))
    print("ref  " + " ".join(f"{v:6.1f}" for v in ref_p90))
    print("hooks broken during each pull:")
    for i, eta in enumerate(etas):
        print(f"{eta:.1f}  " + " ".join(f"{v:6d}" for v in broken[i]))
    _plot_void(etas, thetas, {"peak": peak, "p90": p90}, args.weak_threshold, out / "void_map.png")
    return {"etas": list(etas), "thetas": list(thetas), "peak_force": peak, "hooks_broken": broken,
            "held": held, "rest_force": rest_force, "settle_broken": settle_broken, "peeled_lift_at_90_m": lift,
            "weak_threshold_N": args.weak_threshold, "weak_share": weak_abs, "weak_share_rel20": weak_rel,
            "weak_share_excess": weak_excess, "weak_share_p90": weak_p90, "p90_force": p90,
            "weak_share_by_threshold": sweep,
            "reference_peak_force": ref_peak, "reference_p90_force": ref_p90,
            "map_max_N": finite_max, "weak_trend": trend, "weak_trends": trends, "primitives": args.void_primitives}


def _trend(x, y) -> dict:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 2:
        return {"spearman": None, "change": None, "grows": None}
    rank = lambda v: np.argsort(np.argsort(v, kind="stable"), kind="stable").astype(float)  # noqa: E731
    rx, ry = rank(x), rank(y)
    rho = None if ry.std() == 0 or rx.std() == 0 else float(np.corrcoef(rx, ry)[0, 1])
    change = float(y[-1] - y[0])
    return {"spearman": None if rho is None else round(rho, 3), "change": round(change, 3),
            "grows": bool(change > 0 and (rho is None or rho > 0))}


def _plot_void(etas, thetas, maps, threshold, path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(maps), figsize=(8 * len(maps), 4.5), squeeze=False)
    half = 0.5 * (thetas[1] - thetas[0]) if len(thetas) > 1 else 7.5
    for ax, (label, values) in zip(axes[0], maps.items()):
        im = ax.imshow(values, origin="lower", aspect="auto", cmap="Greys",
                       extent=(thetas[0] - half, thetas[-1] + half, -0.5, len(etas) - 0.5))
        ax.set_yticks(range(len(etas)), [f"{e:.1f}" for e in etas])
        ax.set_xticks(thetas)
        ax.set_xlabel("theta (deg): 0 = along the surface over the strip, 90 = up, 180 = back along the surface",
                      fontsize=8)
        ax.set_ylabel("pre-peeled fraction eta")
        for i in range(len(etas)):
            for j, t in enumerate(thetas):
                v = values[i, j]
                ax.text(t, i, f"{v:.0f}", ha="center", va="center", fontsize=6,
                        color="red" if v < threshold else ("white" if v > 0.5 * np.nanmax(values) else "black"))
        fig.colorbar(im, ax=ax, label=f"{label} |f1+f2| (N)")
        ax.set_title(f"tactile void, {label} net force over the pull (red: under {threshold:g} N)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- cone
def run_cone(args, out: Path) -> dict:
    from velcro_rl.envs import Geometry, load

    surfaces = {"flat": Geometry("flat")}
    for r in args.cone_radii:
        surfaces[f"cylinder_r{r:g}"] = Geometry("cylinder", radius=r)
    extra = dict(args.overrides, **({} if args.max_actions is None else {"max_actions": args.max_actions}))
    results = {}
    bar = _tqdm(total=len(surfaces) * len(args.thetas), desc="cone")
    for name, geometry in surfaces.items():
        env = load(geometry, **extra)
        ph = env.physics
        params = env.task.params
        rows = []
        for theta in args.thetas:
            env.reset()
            start = ph.gripper_position()
            path = [start]
            direction = pull_direction(theta)
            outcome, peaks, broken = "time_limit", [], 0
            for _ in range(params.max_actions):
                r = primitive(ph, direction * params.delta, params.steps_per_action)
                peaks.append(r["peak_force"])
                broken += r["broken"]
                path.append(ph.gripper_position())
                if r["diverged"]:
                    outcome = "diverged"
                elif r["success"]:
                    outcome = "success"
                elif not r["holding"]:
                    outcome = "lost_hold"
                else:
                    continue
                break
            rows.append({"theta": theta, "outcome": outcome, "primitives": len(peaks), "broken": broken,
                         "peeled_fraction": float(ph.peeled_fraction()),
                         "peak_force": float(max(peaks)) if peaks else 0.0,
                         "path_xz": np.asarray(path)[:, [0, 2]].round(4).tolist()})
            bar.update(1)
            bar.set_postfix(surface=name, theta=theta, last=outcome)
        results[name] = {"geometry": str(geometry), "radius": geometry.radius if geometry.kind == "cylinder" else None,
                         "runs": rows, "delta": params.delta, "max_actions": params.max_actions}
        env.close()
    if hasattr(bar, "close"):
        bar.close()

    print("\n== peeling cone: straight pulls at theta (deg), outcome / primitives / peeled %")
    print(f"{'surface':16s} " + " ".join(f"{t:>11.0f}" for t in args.thetas))
    for name, res in results.items():
        cells = []
        for row in res["runs"]:
            mark = {"success": "OK", "lost_hold": "lost", "time_limit": "limit", "diverged": "div"}[row["outcome"]]
            cells.append(f"{mark}/{row['primitives']}/{100 * row['peeled_fraction']:.0f}".rjust(11))
        print(f"{name:16s} " + " ".join(cells))
    for name, res in results.items():
        ok = [row["theta"] for row in res["runs"] if row["outcome"] == "success"]
        res["success_thetas"] = ok
        print(f"{name:16s} success at theta = {ok if ok else 'none'}")
    _plot_cone(results, out / "cone.png")
    return results


def _plot_cone(results: dict, path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4), squeeze=False)
    for ax, (name, res) in zip(axes[0], results.items()):
        s = np.linspace(0, 0.72, 100)
        r = res["radius"]
        if r:
            x, z = r * np.sin(s / r), r * (np.cos(s / r) - 1)
            phi = np.linspace(-np.pi, np.pi, 200)
            ax.fill(r * np.sin(phi), r * (np.cos(phi) - 1), color="#b08050", alpha=0.5)
        else:
            x, z = s, 0 * s
            ax.fill([-1, 1.5, 1.5, -1], [0, 0, -1, -1], color="#b08050", alpha=0.5)
        ax.plot(x, z, "k", lw=3)
        for row in res["runs"]:
            p = np.asarray(row["path_xz"])
            ax.plot(p[:, 0], p[:, 1], color="g" if row["outcome"] == "success" else "r", lw=1)
        ax.set_xlim(-1.0, 1.2)
        ax.set_ylim(-1.2, 1.2)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("z (m)")
    fig.suptitle("straight pulls at theta: green success, red failure (lost hold / time limit)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- ambiguity
PEEL_PULLS = {f"theta{t}": pull_direction(t) for t in (30, 45, 60, 90)}
WRONG_PULLS = {"side+y": np.array([0.0, 1.0, 0.0]), "side-y": np.array([0.0, -1.0, 0.0]),
               "down-z": np.array([0.0, 0.0, -1.0]), "over_strip_theta0": pull_direction(0),
               "back_theta180": pull_direction(180)}


def run_ambiguity(args, out: Path) -> dict:
    from velcro_rl.envs import Geometry, load

    env = load(Geometry("flat"), **args.overrides)
    ph = env.physics
    params = env.task.params
    pulls = {("peel", k): v for k, v in PEEL_PULLS.items()}
    pulls.update({("wrong", k): v for k, v in WRONG_PULLS.items()})
    if args.ambiguity_pulls != "all":
        keep = set(args.ambiguity_pulls.split(","))
        pulls = {key: v for key, v in pulls.items() if key[1] in keep}
    rows = []
    bar = _tqdm(total=len(args.ambiguity_etas) * len(pulls), desc="ambiguity")
    for eta in args.ambiguity_etas:
        columns = int(round(eta * ph.params.columns))
        for (kind, name), direction in pulls.items():
            _fresh_state(env, columns)
            r = straight_pull(ph, direction, params.delta, params.steps_per_action, args.ambiguity_primitives)
            rows.append({"eta": eta, "kind": kind, "pull": name, "peak_force": r["peak_force"],
                         "p90_force": r["p90_force"],
                         "broken": r["broken"], "outcome": r["outcome"]})
            bar.update(1)
    if hasattr(bar, "close"):
        bar.close()
    env.close()

    def dist(kind):
        f = np.array([r["peak_force"] for r in rows if r["kind"] == kind])
        b = np.array([r["broken"] for r in rows if r["kind"] == kind])
        if f.size == 0:
            return {"n": 0, "median_N": None, "max_N": None, "min_N": None, "median_broken": None, "max_broken": None}
        q = np.array([r["p90_force"] for r in rows if r["kind"] == kind])
        return {"n": int(f.size), "median_N": float(np.median(f)), "median_p90_N": float(np.median(q)),
                "max_N": float(f.max()), "min_N": float(f.min()),
                "median_broken": float(np.median(b)), "max_broken": int(b.max())}

    summary = {"peel": dist("peel"), "wrong": dist("wrong")}
    # Peeling pulls that actually broke hooks (the others moved through slack: no strip feedback at all).
    peeling = [r for r in rows if r["kind"] == "peel" and r["broken"] > 0]
    summary["peel_breaking"] = {"n": len(peeling),
                                "median_N": float(np.median([r["peak_force"] for r in peeling])) if peeling else None}
    summary["wrong_over_peel_median"] = (summary["wrong"]["median_N"] / summary["peel"]["median_N"]
                                         if summary["peel"]["median_N"] and summary["wrong"]["median_N"] is not None
                                         else None)
    print(f"\n== ambiguity: peak |f1+f2| (N) / hooks broken over {args.ambiguity_primitives} primitives from "
          "pre-peeled flat states")
    names = [k for _, k in pulls]
    print(f"{'eta':4s} " + " ".join(f"{n:>17s}" for n in names))
    for eta in args.ambiguity_etas:
        cells = [f"{r['peak_force']:7.1f}/{r['broken']:3d}" + ("L" if r["outcome"] == "lost_hold" else " ")
                 for r in rows if r["eta"] == eta]
        print(f"{eta:.1f}  " + " ".join(c.rjust(17) for c in cells))
    for kind in ("peel", "wrong"):
        s = summary[kind]
        if not s["n"]:
            continue
        print(f"{kind:5s}: median {s['median_N']:.1f} N, max {s['max_N']:.1f} N, min {s['min_N']:.1f} N, "
              f"median hooks broken {s['median_broken']:.0f}")
    pb = summary["peel_breaking"]
    print(f"peel pulls that broke hooks: {pb['n']}, median {pb['median_N']} N")
    ratio = summary["wrong_over_peel_median"]
    print(f"wrong/peel median force ratio = {ratio:.2f}" if ratio is not None else "wrong/peel ratio: -")
    return {"rows": rows, "summary": summary, "etas": list(args.ambiguity_etas),
            "primitives": args.ambiguity_primitives}


# ---------------------------------------------------------------------------------------------- main
def stop_rule_threshold(default: float = 15.0) -> float:
    """``DEFAULT_FORCE_THRESHOLD`` of velcro_rl/envs/transforms.py (the multi-step stop rule), read from
    the source without importing it (it imports torch)."""
    import ast

    try:
        tree = ast.parse((_common.REPO / "velcro_rl" / "envs" / "transforms.py").read_text())
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "DEFAULT_FORCE_THRESHOLD"
                                                    for t in node.targets):
                return float(ast.literal_eval(node.value))
    except (OSError, SyntaxError, ValueError):
        pass
    return default


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="episodes per test case and baseline [100]")
    p.add_argument("--out", type=Path, default=_common.REPO / "benchmarks" / "out" / "fidelity")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated subset of {','.join(SECTIONS)}")
    p.add_argument("--cases", default="1,2,3")
    p.add_argument("--episode-timeout", type=float, default=300.0,
                   help="wall seconds after which a baseline episode is abandoned and counted as 'timeout' [300]")
    p.add_argument("--max-actions", type=int, default=None,
                   help="override the task's max_actions (baselines and cone) [task default]")
    p.add_argument("--thetas", default=",".join(str(t) for t in range(0, 181, 15)), help="deg, void and cone")
    p.add_argument("--void-etas", default=",".join(f"{e / 10:.1f}" for e in range(10)))
    p.add_argument("--void-primitives", type=int, default=3)
    p.add_argument("--weak-threshold", type=float, default=None,
                   help="N, weak = peak net force under it [the multi-step stop rule's DEFAULT_FORCE_THRESHOLD]")
    p.add_argument("--cone-radii", default="0.6,0.9,1.2")
    p.add_argument("--ambiguity-etas", default="0,0.2,0.5,0.8")
    p.add_argument("--ambiguity-primitives", type=int, default=3)
    p.add_argument("--ambiguity-pulls", default="all", help="comma-separated pull names, or all")
    _common.add_overrides_argument(p)
    args = p.parse_args(argv)
    args.overrides = _common.parse_overrides(args.set)
    if args.quick:
        args.episodes = min(args.episodes, 1)
        args.max_actions = args.max_actions or 3
        args.thetas = "90"
        args.void_etas = "0,0.5"
        args.void_primitives = 1
        args.cone_radii = "0.9"
        args.max_actions = min(args.max_actions, 2)
        args.ambiguity_etas = "0.5"
        args.ambiguity_primitives = 1
        args.ambiguity_pulls = "theta45,side+y"
    if args.weak_threshold is None:
        args.weak_threshold = stop_rule_threshold()
    args.only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = set(args.only) - set(SECTIONS)
    if unknown:
        p.error(f"unknown section(s) {sorted(unknown)}; choose from {SECTIONS}")
    args.cases = [int(c) for c in args.cases.split(",") if c.strip()]
    args.thetas = _floats(args.thetas)
    args.void_etas = _floats(args.void_etas)
    args.cone_radii = _floats(args.cone_radii)
    args.ambiguity_etas = _floats(args.ambiguity_etas)
    return args


def headline(results: dict) -> dict:
    """The figures for the last JSON line."""
    h = {}
    if "baselines" in results:
        h["baselines"] = {name: {case: {k: s[k] for k in ("eta", "t_f", "G", "hist", "counts", "episodes")}
                                 for case, s in per_case.items()}
                          for name, per_case in results["baselines"]["summary"].items()}
    if "void" in results:
        v = results["void"]
        h["void"] = {"etas": v["etas"], "thetas": v["thetas"], "weak_threshold_N": v["weak_threshold_N"],
                     "weak_share": v["weak_share"], "weak_share_rel20": v["weak_share_rel20"],
                     "weak_share_excess": v["weak_share_excess"], "weak_share_p90": v["weak_share_p90"],
                     "map_max_N": v["map_max_N"], "weak_trend": v["weak_trend"], "weak_trends": v["weak_trends"],
                     "peak_force": v["peak_force"], "reference_peak_force": v["reference_peak_force"],
                     "weak_share_by_threshold": v["weak_share_by_threshold"],
                     "settle_broken": v["settle_broken"], "peeled_lift_at_90_m": v["peeled_lift_at_90_m"]}
    if "cone" in results:
        h["cone"] = {name: {"success_thetas": r["success_thetas"],
                            "outcomes": {str(int(row["theta"])): row["outcome"] for row in r["runs"]},
                            "peeled": {str(int(row["theta"])): round(row["peeled_fraction"], 3) for row in r["runs"]}}
                     for name, r in results["cone"].items()}
    if "ambiguity" in results:
        s = results["ambiguity"]["summary"]
        h["ambiguity"] = {"peel_median_N": s["peel"]["median_N"], "peel_max_N": s["peel"]["max_N"],
                          "wrong_median_N": s["wrong"]["median_N"], "wrong_max_N": s["wrong"]["max_N"],
                          "wrong_over_peel_median": s["wrong_over_peel_median"],
                          "peel_median_broken": s["peel"]["median_broken"],
                          "wrong_median_broken": s["wrong"]["median_broken"],
                          "peel_breaking_n": s["peel_breaking"]["n"],
                          "peel_breaking_median_N": s["peel_breaking"]["median_N"]}
    return h


def main(argv=None) -> dict:
    args = parse_args(argv)
    if hasattr(signal, "SIGUSR1"):  # `kill -USR1 <pid>` prints every thread's Python stack to stderr
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    machine = machine_info()  # at the start: the commit being measured
    import dataclasses

    from velcro_rl.envs.registry import split_params

    # the parameters in effect: the defaults with this run's --set overrides, split as load() splits them
    task_params, model_params = split_params(**args.overrides)
    params = {"task": dataclasses.asdict(task_params), "model": dataclasses.asdict(model_params)}
    print(f"velcro fidelity benchmark: sections {args.only}, episodes {args.episodes}, quick {args.quick}")
    print(f"task parameters {params['task']}")
    results, timings = {}, {}
    runners = {"baselines": run_baselines, "void": run_void, "cone": run_cone, "ambiguity": run_ambiguity}
    for section in SECTIONS:
        if section in args.only:
            t0 = time.perf_counter()
            results[section] = runners[section](args, args.out)
            timings[section] = round(time.perf_counter() - t0, 1)
            print(f"[{section}: {timings[section]:.1f} s]")
    wall = time.perf_counter() - start
    final = {"benchmark": "fidelity", "sections": args.only, "episodes": args.episodes, "quick": args.quick,
             "overrides": args.overrides,
             **headline(results), "params": params, "machine": machine, "section_wall_s": timings,
             "wall_s": round(wall, 1), "out": str(args.out)}
    return _common.save_and_emit(args.out / "fidelity.json", final, details=results)


if __name__ == "__main__":
    main()
