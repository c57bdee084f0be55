"""Helpers shared by the simulator benchmarks (fidelity.py, sim_speed.py). Never imports torch.

Conventions used by the benchmarks:

* net fingertip force: ``|f1 + f2|`` with ``f1 = tactile[:, 0:3]``, ``f2 = tactile[:, 6:9]`` (the grip
  squeeze cancels in the sum, what is left is the pull the tab exerts on the fingers);
* pulling angle ``theta`` (deg) in the vertical plane of the strip axis, measured at the handle end of an
  untilted, unrotated strip: ``d(theta) = cos(theta) * t + sin(theta) * n`` with ``t`` the strip's +x
  (along the surface, from the handle toward the part still attached) and ``n`` the outward surface
  normal. theta = 0 slides along the surface over the strip, 45 is the geom-greedy 135-degree peel,
  90 straight off the surface, 180 along the surface away from the strip (pure shear). This is the paper's
  "angle between the peeling direction and the x-axis" (section III, Fig. 2 and Fig. 4) with the x-axis
  along the strip.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import socket
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def add_overrides_argument(parser) -> None:
    """``--set NAME=VALUE`` (repeatable): a model or task parameter of ``velcro_rl.envs.load``."""
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a model or task parameter of load() (VALUE in JSON), e.g. --set "
                             "grip_force=80 or --set hook_fold_opening=true")


def parse_overrides(items) -> dict:
    """``["name=json", ...]`` -> ``{name: value}``; a value that is not JSON is an error naming it."""
    overrides = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise SystemExit(f"--set {item!r}: expected NAME=VALUE")
        try:
            overrides[name.strip()] = json.loads(value)
        except json.JSONDecodeError as err:
            raise SystemExit(f"--set {item!r}: VALUE must be JSON (true, 80, 0.5, [1, 2]): {err}") from None
    return overrides


def utc_now() -> str:
    """The current UTC time as ``YYYY-MM-DDTHH:MM:SSZ`` (the format of every benchmark's dates)."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def machine_info() -> dict:
    """Host, CPU and library versions, and the UTC date."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"host": socket.gethostname(), "cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version(),
            "date_utc": utc_now()}
    try:
        info["load_avg_1min"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    try:
        import mujoco

        info["mujoco"] = mujoco.__version__
    except Exception:  # pragma: no cover
        pass
    info["numpy"] = np.__version__
    try:
        import subprocess

        info["git_commit"] = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                                            capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "velcro_rl"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        info["velcro_rl_dirty"] = bool(dirty)
        if dirty:  # which uncommitted simulator state was measured
            import hashlib

            diff = subprocess.run(["git", "-C", str(REPO), "diff", "HEAD", "--", "velcro_rl"],
                                  capture_output=True, timeout=10).stdout
            info["velcro_rl_diff_sha1"] = hashlib.sha1(diff).hexdigest()[:12]
            info["velcro_rl_dirty_files"] = dirty.splitlines()
    except Exception:  # pragma: no cover
        pass
    return info


def net_force(tactile) -> np.ndarray:
    """[n] net fingertip force magnitude ``|f1 + f2|`` (N) of each tactile sample ([n, 12] rows)."""
    t = np.asarray(tactile, float).reshape(-1, 12)
    if t.size == 0:
        return np.zeros(0)
    return np.linalg.norm(t[:, 0:3] + t[:, 6:9], axis=1)


def pull_direction(theta_deg: float, tangent=(1.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit ``cos(theta) t + sin(theta) n`` (see the module docstring)."""
    th = np.radians(theta_deg)
    d = np.cos(th) * np.asarray(tangent, float) + np.sin(th) * np.asarray(normal, float)
    return d / np.linalg.norm(d)


def pre_peel(physics, columns: int) -> None:
    """Detaches the hooks of the first ``columns`` columns (node index = column * rows + row).

    The peeled nodes stay where they were (lying on the surface, free: no hook force, the surface only
    pushes, the strip model has no friction), held to the rest of the strip by the in-plane links.
    """
    rows = physics.params.rows
    physics.strip.attached[: columns * rows] = False


def primitive(physics, displacement, nsteps: int) -> dict:
    """One straight move of the gripper by ``displacement`` (m, world) over ``nsteps`` MuJoCo steps.

    Returns the net fingertip force of each sample (``forces``), its peak and mean, hooks broken, and
    whether the hold and the simulation survived.
    """
    physics.begin_move(np.asarray(displacement, float), nsteps)
    physics.step(nsteps)
    force = net_force(physics.tactile_samples)
    return {"forces": force,
            "peak_force": float(force.max()) if force.size else 0.0,
            "mean_force": float(force.mean()) if force.size else 0.0,
            "samples": int(force.size),
            "broken": int(physics.hooks_broken_in_move()),
            "holding": bool(physics.holding()),
            "diverged": bool(physics.diverged),
            "success": not bool(physics.hooks_attached().any())}


def straight_pull(physics, direction, delta: float, nsteps: int, max_primitives: int) -> dict:
    """Repeats :func:`primitive` along ``direction`` until success, lost hold, divergence or the limit.

    ``peak_force`` is the largest net force of any sample of the pull; ``p90_force`` the 90th percentile
    of all its samples (robust to single-sample spikes)."""
    direction = np.asarray(direction, float)
    peaks, broken, forces = [], 0, []
    outcome = "time_limit"
    for _ in range(max_primitives):
        r = primitive(physics, direction * delta, nsteps)
        peaks.append(r["peak_force"])
        forces.append(r["forces"])
        broken += r["broken"]
        if r["diverged"]:
            outcome = "diverged"
            break
        if r["success"]:
            outcome = "success"
            break
        if not r["holding"]:
            outcome = "lost_hold"
            break
    return {"outcome": outcome, "primitives": len(peaks), "broken": broken,
            "peeled_fraction": float(physics.peeled_fraction()),
            "peak_force": float(max(peaks)) if peaks else 0.0, "peaks": peaks,
            "p90_force": float(np.percentile(np.concatenate(forces), 90)) if forces and sum(map(len, forces)) else 0.0}


def sign_test_p(a_only: int, b_only: int) -> float:
    """Exact two-sided sign test (McNemar's exact test) on paired outcomes: ``a_only`` episodes only
    A succeeded on, ``b_only`` only B; 1.0 when there is no discordant pair."""
    discordant = a_only + b_only
    if not discordant:
        return 1.0
    import math

    tail = sum(math.comb(discordant, k) for k in range(min(a_only, b_only) + 1)) / 2.0 ** discordant
    return min(1.0, 2.0 * tail)


def jsonable(o):
    """``o`` with numpy types converted and non-finite floats replaced by None (strict JSON)."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, Path):
        return str(o)
    return o


def save_and_emit(path: Path, result: dict, **details) -> dict:
    """Writes ``result`` plus ``details`` (the per-run rows) as strict JSON to ``path``, prints
    ``result`` as the LAST stdout line (:func:`emit_json`) and returns it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(jsonable({**result, **details}), f, indent=1)
    emit_json(result)
    return result


def emit_json(result: dict) -> None:
    """Prints ``result`` as one strict JSON line, flushed: the benchmarks' LAST stdout line."""
    sys.stdout.flush()
    print(json.dumps(jsonable(result)), flush=True)


class Timer:
    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start
