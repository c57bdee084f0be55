"""What one strip step costs, part by part, at the states of a real peel.

Records the strip's inputs at every strip step of one GeomGreedy peel (``--case``, ``--index``; the
full confirmation rule), then, at every ``--every``-th recorded state, times on one pinned core:

* ``full_rule_us``: the whole compiled step (``strip_newton``) with a full confirming solve;
* ``chord_rule_us``: the same step with ``chord_confirm`` (a chord step confirms instead);
* ``one_solve_us``: one linearised solve and the handle's condensation (``iterations=1``);
* ``banded_solve_us`` / ``banded_solve6_us``: the banded triangular solves alone, on that state's
  factor, for one and for six right-hand sides (the condensation's);

each the median over ``--repeats`` calls, and over the states their medians. It says where a strip
step's time goes, to choose what to make faster; whole actions are timed by ``sim_speed.py``.
The LAST stdout line is one JSON object.

Usage::

    .venv/bin/python benchmarks/strip_step_parts.py
    .venv/bin/python benchmarks/strip_step_parts.py --case 3 --index 5 --every 25
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit_json, machine_info
from sim_speed import pin_to_one_cpu


def record_peel(case: int, index: int, chord: bool = False):
    """One GeomGreedy peel of test geometry ``index`` of ``case`` (``chord``: under the chord rule):
    the env it ran in, copies of the compiled strip step's inputs at each of its strip steps, and the
    hooks it peeled."""
    from velcro_rl.baselines import GeomGreedy
    from velcro_rl.envs import load, test_set

    env = load(test_set(case)[index], privileged=True, strip_chord_confirm=chord)
    strip, step, states = env.physics.strip, env.physics.strip.step, []

    def recording_step(handle_points, handle_centre, dt):
        handle_points = np.ascontiguousarray(handle_points, float)
        handle_centre = np.ascontiguousarray(handle_centre, float)
        strip._update_fold(handle_points)  # the fold is part of the state the step starts from
        inputs = strip._solve_inputs(handle_points, handle_centre, dt)
        states.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in inputs))
        step(handle_points, handle_centre, dt)

    strip.step = recording_step
    policy, timestep, peeled = GeomGreedy(), env.reset(), 0.0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        peeled += timestep.reward
    return env, states, peeled


def median_call_us(call, repeats: int) -> float:
    call()  # warm: compiled, caches filled
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(times))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--case", type=int, default=2)
    p.add_argument("--index", type=int, default=0, help="test-set geometry of the peel [0]")
    p.add_argument("--every", type=int, default=50, help="time every n-th recorded strip state [50]")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--cpu", type=int, default=None, help="CPU to pin to [first allowed]")
    args = p.parse_args(argv)
    cpu = pin_to_one_cpu(args.cpu)

    from velcro_rl.envs import banded, strip_kernels

    env, states, _ = record_peel(args.case, args.index)
    strip = env.physics.strip
    params = strip.params
    positions, scratch = np.empty_like(strip.positions), np.empty_like(strip.positions)
    response, stiffness, wrench = np.zeros((strip._n, 6)), np.empty((6, 6)), np.empty(6)
    band = np.zeros_like(strip._band)
    rows = []
    for inputs in states[args.every // 2::args.every]:
        def step(iterations, chord, inputs=inputs):
            strip_kernels.strip_newton(*inputs, iterations, params.wrench_tolerance, chord, positions, response,
                                       stiffness, wrench, band, scratch)

        n = int(strip_kernels.solved_dofs(inputs[10], strip.rows, inputs[1]))
        row = {"dofs": n,
               "full_rule_us": median_call_us(lambda: step(params.newton_iterations, False), args.repeats),
               "chord_rule_us": median_call_us(lambda: step(params.newton_iterations, True), args.repeats),
               "one_solve_us": median_call_us(lambda: step(1, False), args.repeats)}
        factor = band.copy()  # the last call's factor: one solve's
        rhs, rhs6 = np.ones(strip._n), np.ones((strip._n, 6))
        row["banded_solve_us"] = median_call_us(lambda f=factor, b=rhs, m=n: banded.banded_solve(f, b, m),
                                                args.repeats)
        row["banded_solve6_us"] = median_call_us(lambda f=factor, b=rhs6, m=n: banded.banded_solve6(f, b, m),
                                                 args.repeats)
        rows.append(row)
    summary = {key: float(np.median([r[key] for r in rows])) for key in rows[0]}
    print(f"case {args.case} geometry {args.index}: {len(states)} strip steps, {len(rows)} timed (cpu {cpu})")
    for key, value in summary.items():
        print(f"  {key:18s} {value:8.1f}")
    result = {"benchmark": "strip_step_parts", "case": args.case, "index": args.index, "strip_steps": len(states),
              "timed_states": len(rows), "median": summary, "cpu": cpu, "machine": machine_info()}
    emit_json(result)
    return result


if __name__ == "__main__":
    main()
