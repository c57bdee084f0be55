"""Speed of the velcro simulator on one core, per test case.

Single core: OMP/OPENBLAS/MKL threads are set to 1 before numpy is imported, and the process is pinned
to one CPU with ``os.sched_setaffinity`` where available (``--cpu``, default the first allowed CPU).
torch is never imported.

For each test case (its fixed test geometries, in order, one env for all of them) it measures:

* ``load_s``: ``velcro_rl.envs.load(...)`` (MJCF build + compile + first geometry), median of repeats;
* ``reset_s``: ``env.reset()`` = set_geometry + grasp, median over episodes;
* ``action_ms``: wall time of one ``env.step`` under a FIXED RANDOM POLICY (uniform over the 6 actions,
  ``numpy.random.default_rng(--seed)``), ``--actions`` full-length actions per repeat, auto-resetting
  when an episode ends (random pulls often lose the hold early). An episode's last action is excluded
  (a lost hold stops the move early, so it is cheaper than a full one; counted in
  ``terminal_actions_excluded``); median and p90 over actions, and the median of the per-repeat medians;
* ``episode_measured_s``: the median wall time of the episodes that ended within the timed actions,
  timed from the reset to the last step (with ``--policy geom_greedy`` these are whole peels; a random
  policy loses the hold within a few actions), their median length ``episode_measured_actions`` and the
  slowest (``episode_measured_max_s``). The episode target is judged on these measured episodes;
* ``episode_s_computed``: for comparison only, what a full ``max_actions`` episode would cost,
  ``reset_s + max_actions * median action_ms`` (an estimate: a random policy rarely survives 200 actions);
* ``mj_step_us``: ``mujoco.mj_step(model, data)`` alone, on a copy of a holding state (reset, then one
  +z primitive; the strip coupling force frozen), median per call; and with noslip off as a diagnostic;
* ``mujoco_steps_per_action`` and ``strip_solves_per_action``: counted in one instrumented pass (the
  physics' compiled ``_advance(steps)`` loop, or ``_mujoco_step`` in code before it, and the strip's ``step``
  wrapped on the instance), and the median cost of one strip solve (``strip_solve_ms``) and the shares of
  the action's time in MuJoCo steps (with their coupling) and strip solves.

Wall times on a shared, loaded machine overstate the cost; ``action_cpu_ms`` / ``episode_cpu_s`` /
``mj_step_cpu_us`` give the process CPU time of the same calls (the episode's reset scaled by the
actions' CPU/wall ratio), and the 1-minute load average is recorded.

Targets (printed next to the figures): <= 20 ms per action (aim 5 ms), <= 4 s for the slowest measured episode.
The LAST stdout line is one JSON object.

Usage::

    .venv/bin/python benchmarks/sim_speed.py
    .venv/bin/python benchmarks/sim_speed.py --quick     # seconds, for the smoke test
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
             "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import copy  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit_json, machine_info  # noqa: E402

TARGET_ACTION_MS = 20.0
AIM_ACTION_MS = 5.0
TARGET_EPISODE_S = 4.0


def pin_to_one_cpu(cpu: int | None) -> int | None:
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[0] if cpu is None or cpu not in allowed else cpu
    os.sched_setaffinity(0, {chosen})
    return chosen


def _median(values) -> float | None:
    return float(np.median(values)) if len(values) else None


def measure_case(case: int, args) -> dict:
    import mujoco

    from velcro_rl.envs import load, test_set

    geoms = test_set(case)
    extra = {} if args.max_actions is None else {"max_actions": args.max_actions}

    load_times = []
    for _ in range(args.load_repeats):
        t0 = time.perf_counter()
        env = load(geoms[0], **extra)
        load_times.append(time.perf_counter() - t0)
        env.close()

    it = iter(geoms * (1 + 10_000 // len(geoms)))
    env = load(lambda rng: next(it), privileged=args.policy == "geom_greedy", **extra)
    params = env.task.params
    rng = np.random.default_rng(args.seed)
    if args.policy == "geom_greedy":
        from velcro_rl.baselines import GeomGreedy

        greedy = GeomGreedy()

        def choose(timestep):
            return greedy(timestep)
    else:
        def choose(timestep):
            return int(rng.integers(6))
    episode_walls, episode_lengths, episode_start, episode_actions = [], [], None, 0

    repeat_medians, all_actions, resets, episodes, terminal, cpu_actions = [], [], [], 0, [], []
    for _ in range(args.repeats):
        actions = []
        t0 = time.perf_counter()
        episode_start, episode_actions = t0, 0
        ts = env.reset()
        resets.append(time.perf_counter() - t0)
        episodes += 1
        while len(actions) < args.actions:
            a = choose(ts)
            c0 = time.process_time()
            t0 = time.perf_counter()
            ts = env.step(a)
            elapsed = time.perf_counter() - t0
            cpu = time.process_time() - c0
            episode_actions += 1
            if not ts.last():
                actions.append(elapsed)  # full-length actions only (a lost hold cuts the move short)
                cpu_actions.append(cpu)
            else:
                terminal.append(elapsed)
            if ts.last():
                episode_walls.append(time.perf_counter() - episode_start)  # reset + every action, measured
                episode_lengths.append(episode_actions)
                episode_actions = 0
                t0 = time.perf_counter()
                episode_start = t0
                ts = env.reset()
                resets.append(time.perf_counter() - t0)
                episodes += 1
        repeat_medians.append(float(np.median(actions)))
        all_actions.extend(actions)

    # Instrumented pass: count and time MuJoCo steps and strip solves inside actions. MuJoCo steps run
    # in compiled batches (``_advance(steps)``, the strip coupling included); older code stepped one at
    # a time (``_mujoco_step``), which is timed the same way so old and new can be compared.
    ph = env.physics
    counts = {"mj": 0, "strip": 0}
    strip_times = []
    mj_times = []
    mj_name = "_advance" if hasattr(ph, "_advance") else "_mujoco_step"
    original_mj = getattr(ph, mj_name)
    original_strip = ph.strip.step

    def timed_mj(*a, **k):
        t = time.perf_counter()
        original_mj(*a, **k)
        mj_times.append(time.perf_counter() - t)
        counts["mj"] += a[0] if mj_name == "_advance" else 1

    def timed_strip(*a, **k):
        t = time.perf_counter()
        original_strip(*a, **k)
        strip_times.append(time.perf_counter() - t)
        counts["strip"] += 1

    def instrument(on: bool) -> None:
        if on:
            setattr(ph, mj_name, timed_mj)
            ph.strip.step = timed_strip
        else:  # no counting inside reset/grasp
            ph.__dict__.pop(mj_name, None)
            ph.strip.__dict__.pop("step", None)

    ts = env.reset()
    instr_actions, instr_wall = 0, 0.0
    instrument(True)
    try:
        for _ in range(args.instrumented_actions):
            if ts.last():
                instrument(False)
                ts = env.reset()
                instrument(True)
            before = dict(counts), len(mj_times), len(strip_times)
            t0 = time.perf_counter()
            ts = env.step(choose(ts))
            elapsed = time.perf_counter() - t0
            if ts.last():  # a move cut short by a lost hold: keep only full-length actions
                counts.update(before[0])
                del mj_times[before[1]:], strip_times[before[2]:]
                continue
            instr_wall += elapsed
            instr_actions += 1
    finally:
        instrument(False)

    # mj_step alone on a copy of a holding state: a fresh episode's first geometry of the set after one
    # +z primitive (tab in the fingers, foot just off the surface), not whatever state the random
    # policy left (possibly after a lost hold, with no contacts at all).
    env.reset()
    env.step(4)
    m = ph.model.ptr
    d = copy.deepcopy(ph.data.ptr)
    for _ in range(5):
        mujoco.mj_step(m, d)
    step_times = []
    step_cpu = []
    for _ in range(args.mj_repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        for _ in range(args.mj_steps):
            mujoco.mj_step(m, d)
        step_times.append((time.perf_counter() - t0) / args.mj_steps)
        step_cpu.append((time.process_time() - c0) / args.mj_steps)
    # Diagnostic: the same steps with noslip off (restored afterwards), and the contacts in this state.
    noslip = int(m.opt.noslip_iterations)
    no_noslip = []
    if noslip:
        m.opt.noslip_iterations = 0
        try:
            for _ in range(args.mj_repeats):
                c0 = time.process_time()
                for _ in range(args.mj_steps):
                    mujoco.mj_step(m, d)
                no_noslip.append((time.process_time() - c0) / args.mj_steps)
        finally:
            m.opt.noslip_iterations = noslip
    ncon = int(d.ncon)
    env.close()

    action_ms = 1000 * float(np.median(all_actions))
    reset_s = float(np.median(resets))
    n_act = max(1, instr_actions)
    return {
        "load_s": _median(load_times),
        "reset_s": reset_s,
        "action_ms": action_ms,
        "action_ms_p90": 1000 * float(np.percentile(all_actions, 90)),
        "action_cpu_ms": 1000 * float(np.median(cpu_actions)),
        "episode_cpu_s": reset_s * (np.median(cpu_actions) / np.median(all_actions)) + params.max_actions
        * float(np.median(cpu_actions)),
        "mj_step_cpu_us": 1e6 * float(np.median(step_cpu)),
        "mj_step_cpu_us_noslip_off": 1e6 * float(np.median(no_noslip)) if no_noslip else None,
        "noslip_iterations": noslip, "ncon_in_timed_state": ncon,
        "action_ms_median_of_repeats": 1000 * float(np.median(repeat_medians)),
        "actions_measured": len(all_actions),
        "terminal_actions_excluded": len(terminal),
        "episodes_started": episodes,
        "episode_s_computed": reset_s + params.max_actions * action_ms / 1000,
        "episode_s_computed_formula": f"reset_s + {params.max_actions} * action_ms",
        "episodes_measured": len(episode_walls),
        "episode_measured_s": _median(episode_walls),
        "episode_measured_max_s": max(episode_walls) if episode_walls else None,
        "episode_measured_actions": _median(episode_lengths),
        "max_actions": params.max_actions,
        "mj_step_us": 1e6 * float(np.median(step_times)),
        "mujoco_steps_per_action": counts["mj"] / n_act if original_mj is not None else params.steps_per_action,
        "mujoco_steps_per_action_nominal": params.steps_per_action,
        "strip_solves_per_action": counts["strip"] / n_act,
        "strip_solves_per_action_nominal": params.steps_per_action / params.strip_interval,
        "strip_solve_ms": 1000 * _median(strip_times) if strip_times else None,
        "share_mujoco_steps": (sum(mj_times) / instr_wall) if instr_wall and mj_times else None,
        "share_strip_solves": (sum(strip_times) / instr_wall) if instr_wall else None,
        "instrumented_action_ms": 1000 * instr_wall / n_act,
        "nv": int(m.nv), "timestep_s": float(m.opt.timestep),
    }


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default="1,2,3")
    p.add_argument("--actions", type=int, default=None, help="timed actions per repeat [100; 3 with --quick]")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--load-repeats", type=int, default=3)
    p.add_argument("--instrumented-actions", type=int, default=40)
    p.add_argument("--mj-steps", type=int, default=200)
    p.add_argument("--mj-repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="seed of the fixed random policy [0]")
    p.add_argument("--policy", choices=("random", "geom_greedy"), default="random",
                   help="random: uniform over the 6 actions (lightly peeled states, lost holds); geom_greedy: "
                        "peels whole strips, so every peeled extent is timed and episodes complete [random]")
    p.add_argument("--max-actions", type=int, default=None, help="override the task's max_actions")
    p.add_argument("--cpu", type=int, default=None, help="CPU to pin to [first allowed]")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = p.parse_args(argv)
    if args.quick:
        args.cases = "1"
        args.actions = 3 if args.actions is None else args.actions
        args.repeats, args.load_repeats = 1, 1
        args.instrumented_actions, args.mj_steps, args.mj_repeats = 2, 20, 2
    args.actions = 100 if args.actions is None else args.actions
    args.cases = [int(c) for c in args.cases.split(",") if c.strip()]
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    start = time.perf_counter()
    cpu = pin_to_one_cpu(args.cpu)
    machine = machine_info()
    policy = f"fixed random policy seed {args.seed}" if args.policy == "random" else "geom_greedy policy"
    print(f"velcro simulator speed: one core (pinned to CPU {cpu}), {policy}, "
          f"{args.repeats} x {args.actions} actions per case, load avg {machine.get('load_avg_1min')}")
    results = {}
    for case in args.cases:
        results[f"case{case}"] = measure_case(case, args)
        r = results[f"case{case}"]
        ok_a = "OK" if r["action_ms"] <= TARGET_ACTION_MS else "MISS"
        slowest = r["episode_measured_max_s"]
        ok_e = "no episode ended" if slowest is None else ("OK" if slowest <= TARGET_EPISODE_S else "MISS")
        print(f"\n== case {case}")
        print(f"  load()                 {1000 * r['load_s']:8.1f} ms")
        print(f"  reset (geometry+grasp) {1000 * r['reset_s']:8.1f} ms")
        print(f"  per action             {r['action_ms']:8.2f} ms  (p90 {r['action_ms_p90']:.2f})   "
              f"target <= {TARGET_ACTION_MS:g} ms, aim {AIM_ACTION_MS:g} ms: {ok_a}")
        print(f"  per action, CPU time   {r['action_cpu_ms']:8.2f} ms  (process CPU time: what the action costs "
              f"without the other processes sharing the core; 200-action episode {r['episode_cpu_s']:.2f} s)")
        if r["episode_measured_s"] is not None:
            print(f"  measured episodes      {r['episode_measured_s']:8.2f} s   (median of {r['episodes_measured']}, "
                  f"{r['episode_measured_actions']:.0f} actions; slowest {slowest:.2f} s)   "
                  f"target <= {TARGET_EPISODE_S:g} s: {ok_e}")
        print(f"  computed, not measured {r['episode_s_computed']:8.2f} s   ({r['episode_s_computed_formula']}: a full "
              f"{r['max_actions']}-action episode at the median action cost)")
        print(f"  mj_step alone          {r['mj_step_us']:8.1f} us   (CPU {r['mj_step_cpu_us']:.1f} us; nv {r['nv']}, "
              f"dt {1000 * r['timestep_s']:.3f} ms)")
        if r["mj_step_cpu_us_noslip_off"] is not None:
            print(f"    same, noslip off     {r['mj_step_cpu_us_noslip_off']:8.1f} us CPU (noslip_iterations "
                  f"{r['noslip_iterations']}; {r['ncon_in_timed_state']} contacts)")
        print(f"  MuJoCo steps / action  {r['mujoco_steps_per_action']:8.1f}   "
              f"(nominal {r['mujoco_steps_per_action_nominal']})")
        solve = f"{r['strip_solve_ms']:.3f}" if r["strip_solve_ms"] is not None else "-"
        print(f"  strip solves / action  {r['strip_solves_per_action']:8.1f}   "
              f"(nominal {r['strip_solves_per_action_nominal']:g}), {solve} ms each")
        share_mj = r["share_mujoco_steps"]
        share_strip = r["share_strip_solves"]
        print(f"  time shares            MuJoCo steps incl. coupling "
              f"{100 * share_mj if share_mj is not None else float('nan'):.0f} %, strip solves "
              f"{100 * share_strip if share_strip is not None else float('nan'):.0f} % "
              f"(instrumented pass, {r['instrumented_action_ms']:.1f} ms/action)")
    wall = time.perf_counter() - start
    final = {"benchmark": "sim_speed", "quick": args.quick, "policy": (f"uniform random, seed {args.seed}" if args.policy == "random"
                                                               else "geom_greedy (privileged)"),
             "cpu_pinned": cpu, "targets": {"action_ms": TARGET_ACTION_MS, "action_ms_aim": AIM_ACTION_MS,
                                            "episode_s": TARGET_EPISODE_S},
             "cases": results, "machine": machine, "wall_s": round(wall, 1)}
    emit_json(final)
    return final


if __name__ == "__main__":
    main()
