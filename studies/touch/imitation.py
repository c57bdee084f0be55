"""Can a network peel from touch? Imitating GeomGreedy from the policy's own observations (DAgger).

GeomGreedy (privileged: it reads the true peeling boundary) peels every test strip. Here a small
reactive network learns to choose GeomGreedy's primitive from what a learning agent sees, with and
without touch, by DAgger (Ross et al., 2011): round 0 imitates GeomGreedy's own episodes, each later
round runs the learner on fresh training geometries of the case's distribution and labels every state
it visits with GeomGreedy's choice there. Then the learner acts alone, greedily, on the first
``--eval`` test geometries.

Observations (``--obs``):

* ``full``: the last move's tactile summary (mean and last sample of the net force F1 + F2 and net
  torque, 12 values), the gripper position (6) and the previous primitive (one-hot, 6);
* ``no_force``: the position and the previous primitive only (what the no-force ablation sees).

This is a supervised upper reference for the RL agents, not one of the paper's methods: if the
``full`` learner peels far more than the ``no_force`` one, the observation carries the geometry and a
reactive network can use it, so an RL agent that does not is limited by learning, not by the task.

Prints a table per round; the LAST stdout line is JSON with the test success per observation set.

Usage::

    .venv/bin/python studies/touch/imitation.py                         # case 2, full and no_force
    .venv/bin/python studies/touch/imitation.py --case 3 --rounds 4 --episodes 40 --eval 100
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from multiprocessing import get_context
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, machine_info, save_and_emit  # noqa: E402

NUM_ACTIONS = 6
OBS_SETS = ("full", "no_force")


def features(observation, previous_action: int, obs: str) -> np.ndarray:
    """The learner's input (see the module docstring); ``previous_action`` -1 at the start."""
    from velcro_rl.envs import spec

    position = np.asarray(observation[spec.POSITION], float)
    previous = np.zeros(NUM_ACTIONS)
    if previous_action >= 0:
        previous[previous_action] = 1.0
    if obs == "no_force":
        return np.concatenate([position, previous])
    tactile = np.asarray(observation[spec.TACTILE], float).reshape(-1, 12)
    net = np.concatenate([tactile[:, 0:3] + tactile[:, 6:9], tactile[:, 3:6] + tactile[:, 9:12]], axis=1)
    return np.concatenate([net.mean(0) / 20.0, net[-1] / 20.0, position, previous])


class MLPPolicy:
    """A numpy-side wrapper of a torch MLP (state dict in, argmax primitive out)."""

    def __init__(self, state: dict, mean: np.ndarray, std: np.ndarray, hidden: int):
        import torch

        torch.set_num_threads(1)
        self.net = _mlp(len(mean), hidden)
        self.net.load_state_dict(state)
        self.net.eval()
        self.mean, self.std = mean, std

    def __call__(self, x: np.ndarray) -> int:
        import torch

        with torch.no_grad():
            z = torch.as_tensor((x - self.mean) / self.std, dtype=torch.float32)
            return int(self.net(z).argmax())


def _mlp(inputs: int, hidden: int):
    from torch import nn

    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, NUM_ACTIONS))


def _episode(job) -> dict:
    """One episode: the expert acts (``policy`` None) or the learner does; every state gets the
    expert's label."""
    case, geometry_seed, test_index, obs, policy = job
    from velcro_rl.baselines import GeomGreedy
    from velcro_rl.envs import load, spec, test_set

    if test_index is None:
        env = load(f"case{case}", seed=geometry_seed, privileged=True)
    else:
        env = load(test_set(case)[test_index], privileged=True)
    learner = None if policy is None else MLPPolicy(*policy)
    expert, timestep, previous = GeomGreedy(), env.reset(), -1
    xs, ys, agree = [], [], 0
    while not timestep.last():
        label = expert(timestep)  # called every step: its flap-length tracking stays current
        x = features(timestep.observation, previous, obs)
        xs.append(x)
        ys.append(label)
        action = label if learner is None else learner(x)
        agree += int(action == label)
        timestep, previous = env.step(action), action
    return {"x": np.array(xs), "y": np.array(ys), "actions": len(ys), "agree": agree,
            "outcome": spec.Outcome(env.task.outcome).name.lower(),
            "peeled": float(timestep.observation["status"][spec.STATUS_PEELED])}


def fit(x: np.ndarray, y: np.ndarray, hidden: int, epochs: int, seed: int) -> tuple:
    """Cross-entropy fit; returns (state_dict, mean, std, training accuracy)."""
    import torch

    torch.manual_seed(seed)
    mean, std = x.mean(0), x.std(0) + 1e-6
    xt = torch.as_tensor((x - mean) / std, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.long)
    net = _mlp(x.shape[1], hidden)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(epochs):
        for batch in torch.randperm(len(xt)).split(256):
            loss = torch.nn.functional.cross_entropy(net(xt[batch]), yt[batch])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        accuracy = float((net(xt).argmax(-1) == yt).float().mean())
    return {k: v.clone() for k, v in net.state_dict().items()}, mean, std, accuracy


def _summary(rows: list[dict]) -> dict:
    wins = [r for r in rows if r["outcome"] == "success"]
    return {"episodes": len(rows), "success": len(wins) / len(rows),
            "t_f": float(np.mean([r["actions"] for r in wins])) if wins else None,
            "mean_peeled": float(np.mean([r["peeled"] for r in rows])),
            "outcomes": {o: sum(r["outcome"] == o for r in rows) for o in sorted({r["outcome"] for r in rows})}}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", type=int, default=2)
    ap.add_argument("--obs", default="full,no_force")
    ap.add_argument("--rounds", type=int, default=3, help="DAgger rounds after the expert's own round")
    ap.add_argument("--episodes", type=int, default=40, help="training geometries per round")
    ap.add_argument("--eval", type=int, default=50, help="first N test geometries of the case")
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "imitation" / "imitation.json")
    args = ap.parse_args(argv)
    obs_sets = args.obs.split(",")
    if set(obs_sets) - set(OBS_SETS):
        ap.error(f"--obs: choose from {OBS_SETS}")
    started = time.perf_counter()
    results: dict = {}
    with get_context("spawn").Pool(args.workers) as pool:
        for obs in obs_sets:
            xs, ys, policy, rounds = [], [], None, []
            for r in range(args.rounds + 1):
                base = 10_000 * (args.seed + 1) + 1000 * r  # fresh training geometries every round
                rows = pool.map(_episode, [(args.case, base + i, None, obs, policy) for i in range(args.episodes)],
                                chunksize=1)
                xs += [row["x"] for row in rows]
                ys += [row["y"] for row in rows]
                state, mean, std, accuracy = fit(np.concatenate(xs), np.concatenate(ys), args.hidden, args.epochs,
                                                 args.seed)
                collected = _summary(rows)
                rounds.append({"round": r, "samples": int(sum(len(y) for y in ys)), "train_accuracy": accuracy,
                               "collection_success": collected["success"]})
                print(f"{obs:<9} round {r}: {rounds[-1]['samples']:>6} samples, accuracy {accuracy:.3f}, "
                      f"{'expert' if policy is None else 'learner'} peeled {100 * collected['success']:.0f} %",
                      flush=True)
                policy = (state, mean, std, args.hidden)
            test = pool.map(_episode, [(args.case, None, i, obs, policy) for i in range(args.eval)], chunksize=1)
            results[obs] = {"rounds": rounds, "test": _summary(test),
                            "test_agreement": float(sum(t["agree"] for t in test) / sum(t["actions"] for t in test))}
            s = results[obs]["test"]
            print(f"{obs:<9} test on the first {args.eval} case-{args.case} geometries: {100 * s['success']:.0f} % "
                  f"(t_f {s['t_f']}, peeled {s['mean_peeled']:.2f}, agrees with the expert on "
                  f"{100 * results[obs]['test_agreement']:.0f} % of moves) {s['outcomes']}", flush=True)
    result = {"benchmark": "imitation", "expert": "GeomGreedy (privileged)", "case": args.case,
              "rounds": args.rounds, "episodes_per_round": args.episodes, "eval_geometries": args.eval,
              "hidden": args.hidden, "epochs": args.epochs, "seed": args.seed,
              "results": results, "seconds": time.perf_counter() - started, "machine": machine_info()}
    return save_and_emit(args.out, result)


if __name__ == "__main__":
    main()
