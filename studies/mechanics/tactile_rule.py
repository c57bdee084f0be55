"""Is the tactile signal enough to peel? A hand-written rule that sees only the fingertip forces.

The rule (``ForceFollowRule``) reads the net fingertip force ``F = F1 + F2`` of the last move (the
pull of the flap on the gripper: it points from the gripper to the peel front) and keeps a running
estimate of the horizontal direction toward the attached part (the horizontal part of ``F``, while
the flap is taut). Each move it:

* lifts (+z) while the force is below ``--slack-force`` (a slack flap says nothing; lifting takes
  the slack up);
* otherwise moves along the chord from the flap's current direction ``-F/|F|`` to the direction at
  ``--angle`` degrees from the surface behind the front (world +z taken as the surface normal), plus
  ``--lead`` of that direction (to keep the flap extending), as the primitive best aligned with it.

No privileged information, no learning: if this peels much more often than the blind policies
(``blind_policies.py``), the tactile observation carries what a policy needs. Prints a table; the
LAST stdout line is JSON with the success rate, mean finish time and outcomes per case.

Usage::

    .venv/bin/python studies/mechanics/tactile_rule.py                 # first 20 geometries of each case
    .venv/bin/python studies/mechanics/tactile_rule.py --episodes 100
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

DIRECTIONS = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], float)
UP = 4


class ForceFollowRule:
    """The tactile-only rule described in the module docstring."""

    def __init__(self, angle_deg: float = 85.0, lead: float = 0.1, slack_force: float = 3.0, memory: float = 0.7):
        self.angle = np.radians(angle_deg)
        self.lead, self.slack_force, self.memory = lead, slack_force, memory
        self.toward_attached: np.ndarray | None = None

    def __call__(self, timestep) -> int:
        tactile = np.asarray(timestep.observation["tactile"], float).reshape(-1, 12)
        force = (tactile[:, 0:3] + tactile[:, 6:9]).mean(0)
        magnitude = float(np.linalg.norm(force))
        if magnitude <= self.slack_force:
            return UP
        pull = force / magnitude  # from the gripper toward the peel front
        horizontal = pull * np.array([1.0, 1.0, 0.0])
        if np.linalg.norm(horizontal) > 0.05:
            h = horizontal / np.linalg.norm(horizontal)
            b = h if self.toward_attached is None else self.memory * self.toward_attached + (1 - self.memory) * h
            self.toward_attached = b / np.linalg.norm(b)
        if self.toward_attached is None:
            return UP
        target = -np.cos(self.angle) * self.toward_attached + np.sin(self.angle) * np.array([0.0, 0.0, 1.0])
        move = (target + pull) + self.lead * target  # chord from the flap's direction (-pull) to the target
        return int(np.argmax(DIRECTIONS @ move))


def _episode(job) -> dict:
    case, index, kwargs = job
    from velcro_rl.envs import load, spec, test_set

    env = load(test_set(case)[index])
    policy, timestep, actions = ForceFollowRule(**kwargs), env.reset(), 0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        actions += 1
    return {"case": case, "index": index, "outcome": spec.Outcome(env.task.outcome).name.lower(),
            "actions": actions, "peeled": float(timestep.observation["status"][spec.STATUS_PEELED])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20, help="first N geometries of each test case")
    ap.add_argument("--cases", default="1,2,3")
    ap.add_argument("--angle", type=float, default=85.0)
    ap.add_argument("--lead", type=float, default=0.1)
    ap.add_argument("--slack-force", type=float, default=3.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "tactile_rule" / "tactile_rule.json")
    args = ap.parse_args(argv)
    kwargs = {"angle_deg": args.angle, "lead": args.lead, "slack_force": args.slack_force}
    cases = [int(c) for c in args.cases.split(",")]
    jobs = [(c, i, kwargs) for c in cases for i in range(args.episodes)]
    with get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(_episode, jobs)
    summary = {}
    print(f"{'case':<6}{'success':>9}{'t_f':>8}{'peeled':>8}  outcomes")
    for c in cases:
        r = [x for x in rows if x["case"] == c]
        wins = [x for x in r if x["outcome"] == "success"]
        outcomes = {o: sum(x["outcome"] == o for x in r) for o in sorted({x["outcome"] for x in r})}
        summary[f"case{c}"] = {"episodes": len(r), "success": len(wins) / len(r),
                               "t_f": float(np.mean([x["actions"] for x in wins])) if wins else None,
                               "mean_peeled": float(np.mean([x["peeled"] for x in r])), "outcomes": outcomes}
        s = summary[f"case{c}"]
        print(f"{c:<6}{100 * s['success']:>8.0f}%{(s['t_f'] or float('nan')):>8.1f}{s['mean_peeled']:>8.2f}  {outcomes}")
    result = {"benchmark": "tactile_rule", "rule": kwargs, "episodes_per_case": args.episodes, "cases": summary,
              "machine": machine_info()}
    return save_and_emit(args.out, result, episodes=rows)


if __name__ == "__main__":
    main()
