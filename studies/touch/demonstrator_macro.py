"""GeomGreedy as a demonstrator in the agent's macro-action env: one-step versus repeat-aware moves.

The demonstrations of ``demo.*`` are recorded through the agent's own TorchRL env, where a decision
repeats its primitive up to ``tau`` times while the pull is weak. GeomGreedy judged each move by one
step (``repeat=1``); ``repeat=tau`` judges it by where its repeats end (``GeomGreedy.decision_ends``).
This prints both demonstrators' outcomes on the same draws of the demonstration env (the training
config's env with the run's demonstration seed), then one JSON line.

    python studies/touch/demonstrator_macro.py --env case2 --episodes 20 --tau 8
"""

from __future__ import annotations

import argparse
import json
import time

import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import machine_info  # noqa: F401  (puts the repo on sys.path)


def run(env_name: str, episodes: int, tau: int, seed: int, repeat: int) -> dict:
    import torch

    from velcro_rl.baselines.scripted import GeomGreedy
    from velcro_rl.envs import spec as S
    from velcro_rl.envs.torchrl_env import EnvConfig, make_env
    from velcro_rl.training.demonstrations import (
        DEMO_SEED_OFFSET,
        PrivilegedScriptPolicy,
    )

    cfg = EnvConfig(name=env_name, seed=seed + DEMO_SEED_OFFSET, tau=tau, normalize=False,
                    task_kwargs={"privileged": True})
    env = make_env(cfg)
    env.set_seed(cfg.seed)
    policy = PrivilegedScriptPolicy(env, GeomGreedy(repeat=repeat))
    outcomes, decisions, primitives, t0 = [], [], [], time.monotonic()
    with torch.no_grad():
        for _ in range(episodes):
            td = env.rollout(10_000, policy, break_when_any_done=True, auto_reset=True)
            status = td.get(("next", "status"))[-1]
            outcomes.append("success" if status[S.STATUS_SUCCESS] > 0.5 else
                            "lost_hold" if status[S.STATUS_LOST_HOLD] > 0.5 else "timeout")
            decisions.append(int(td.shape[0]))
            primitives.append(int(td.get(("next", "macro_steps")).sum()) if ("next", "macro_steps") in td.keys(True)
                              else None)
    env.close()
    n = len(outcomes)
    ok = [d for d, o in zip(decisions, outcomes) if o == "success"]
    return {"repeat": repeat, "episodes": n, "success": outcomes.count("success") / n,
            "lost_hold": outcomes.count("lost_hold") / n, "timeout": outcomes.count("timeout") / n,
            "mean_decisions_success": sum(ok) / len(ok) if ok else None,
            "primitives": sum(p for p in primitives if p is not None), "decisions": sum(decisions),
            "seconds": time.monotonic() - t0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="case2")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--tau", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0, help="the run's seed (the env uses seed + DEMO_SEED_OFFSET)")
    parser.add_argument("--only", type=int, choices=(0, 1), default=None,
                        help="1: only repeat=1; 0: only repeat=tau (default both)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    repeats = [1, args.tau] if args.only is None else ([1] if args.only == 1 else [args.tau])
    rows = []
    for r in repeats:
        row = run(args.env, args.episodes, args.tau, args.seed, r)
        rows.append(row)
        print(f"repeat={r}: success {row['success']:.0%}, lost hold {row['lost_hold']:.0%}, timeout "
              f"{row['timeout']:.0%}, {row['mean_decisions_success']} decisions per peel, {row['seconds']:.0f} s",
              flush=True)
    print(json.dumps({"benchmark": "demonstrator_macro", "env": args.env, "tau": args.tau, "seed": args.seed,
                      "rows": rows, "machine": machine_info()}))


if __name__ == "__main__":
    main()
