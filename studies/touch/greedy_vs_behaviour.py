"""A trained agent's greedy policy against its own behaviour policy (epsilon-greedy) on its training env.

Resumes a training run's latest checkpoint (copy the run folder first if the run is still going: the
trainer writes into it), then plays ``N`` episodes on the run's own training env, once with the
greedy policy (``ExplorationType.DETERMINISTIC``) and once with its epsilon-greedy behaviour policy
at the checkpoint's epsilon, and prints both success rates. The LAST stdout line is JSON.

Usage::

    .venv/bin/python studies/touch/greedy_vs_behaviour.py outputs/touch_lr/full --episodes 20
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

# isort: off
import velcro_rl  # noqa: F401  (GL order before dm_control)
from torchrl.envs.utils import ExplorationType, set_exploration_type
# isort: on

from velcro_rl.envs import spec
from velcro_rl.train import Trainer


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    trainer = Trainer({"resume": args.run_dir}, overrides=["resume=x", "logger.backend=none",
                                                           "train.async_collection=false"])
    trainer.build()
    result = {"benchmark": "greedy_vs_behaviour", "run_dir": args.run_dir, "episodes": args.episodes,
              "frames": int(trainer.counters["frames"]), "epsilon": float(trainer.schedule.module.eps)}
    try:
        for name, mode in (("greedy", ExplorationType.DETERMINISTIC), ("behaviour", ExplorationType.RANDOM)):
            torch.manual_seed(args.seed)
            success = []
            with torch.no_grad(), set_exploration_type(mode):
                for _ in range(args.episodes):
                    td = trainer.env.rollout(200, trainer.explore_policy, break_when_any_done=True)
                    success.append(float(td["next", "status"][-1][spec.STATUS_SUCCESS]))
            result[f"{name}_success"] = float(np.mean(success))
            print(f"{name:<10} success {100 * result[f'{name}_success']:.0f} %", flush=True)
    finally:
        trainer.close()
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
