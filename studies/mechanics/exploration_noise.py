"""How forgiving is the task of a random move? GeomGreedy with epsilon-random primitives.

The same with ``--policy lift``: the blind constant +z lift with random moves mixed in (a blind
stochastic policy, the kind an epsilon-greedy agent that learned the lift executes in training).

A DQN agent explores with epsilon-greedy actions down to a floor (``exploration.exp_floor``, the
authors' 0.05). If one random primitive at the wrong moment loses the hold, a training episode with
exploration rarely peels the whole strip, so the agent seldom sees the late states of a peel that it
must learn to value. This benchmark measures it without any learning: the privileged GeomGreedy
baseline (100 % on its own) replaces each action, with probability ``eps``, by a uniformly drawn
primitive, on the first ``--episodes`` geometries of each case.

Prints a table; the LAST stdout line is JSON with the success rate and mean peeled fraction per
``eps`` and case.

Usage::

    .venv/bin/python studies/mechanics/exploration_noise.py                      # eps 0, 0.01, 0.02, 0.05, 0.1
    .venv/bin/python studies/mechanics/exploration_noise.py --eps 0.05 --episodes 100 --cases 2
"""

from __future__ import annotations

import argparse
import os
import sys
from multiprocessing import get_context
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit  # noqa: E402

UP = 4  # +z


def _episode(job) -> dict:
    case, index, eps, seed, base = job
    from velcro_rl.baselines import GeomGreedy
    from velcro_rl.envs import load, spec, test_set

    rng = np.random.default_rng([seed, case, index, int(round(eps * 1e6))])
    env = load(test_set(case)[index], privileged=True)
    policy = GeomGreedy() if base == "geom_greedy" else (lambda timestep: UP)
    timestep = env.reset()
    actions = random_actions = 0
    while not timestep.last():
        action = policy(timestep)  # called every step, so its flap-length tracking stays current
        if rng.random() < eps:
            action, random_actions = int(rng.integers(6)), random_actions + 1
        timestep = env.step(action)
        actions += 1
    return {"case": case, "index": index, "eps": eps, "policy": base, "outcome": spec.Outcome(env.task.outcome).name.lower(),
            "actions": actions, "random_actions": random_actions,
            "peeled": float(timestep.observation["status"][spec.STATUS_PEELED])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--eps", default="0,0.01,0.02,0.05,0.1", help="comma-separated random-action probabilities")
    ap.add_argument("--episodes", type=int, default=30, help="first N geometries of each test case")
    ap.add_argument("--cases", default="1,2,3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", choices=("geom_greedy", "lift"), default="geom_greedy",
                    help="the base policy: privileged GeomGreedy, or the blind constant +z lift")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path,
                    default=REPO / "benchmarks" / "out" / "exploration_noise" / "exploration_noise.json")
    args = ap.parse_args(argv)
    epsilons = [float(e) for e in args.eps.split(",")]
    cases = [int(c) for c in args.cases.split(",")]
    jobs = [(c, i, e, args.seed, args.policy) for e in epsilons for c in cases for i in range(args.episodes)]
    with get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(_episode, jobs, chunksize=1)
    summary: dict = {}
    print(f"{'eps':<7}{'case':<6}{'success':>9}{'peeled':>8}{'random/ep':>11}  outcomes")
    for e in epsilons:
        for c in cases:
            r = [x for x in rows if x["case"] == c and x["eps"] == e]
            outcomes = {o: sum(x["outcome"] == o for x in r) for o in sorted({x["outcome"] for x in r})}
            s = {"episodes": len(r), "success": sum(x["outcome"] == "success" for x in r) / len(r),
                 "mean_peeled": float(np.mean([x["peeled"] for x in r])),
                 "random_actions_per_episode": float(np.mean([x["random_actions"] for x in r])), "outcomes": outcomes}
            summary.setdefault(f"eps={e:g}", {})[f"case{c}"] = s
            print(f"{e:<7g}{c:<6}{100 * s['success']:>8.0f}%{s['mean_peeled']:>8.2f}"
                  f"{s['random_actions_per_episode']:>11.1f}  {outcomes}")
    result = {"benchmark": "exploration_noise", "policy": args.policy, "seed": args.seed,
              "episodes_per_case": args.episodes, "results": summary, "machine": machine_info()}
    return save_and_emit(args.out, result, episodes=rows)


if __name__ == "__main__":
    main()
