"""Are a trained agent's Q-values calibrated? Q(s, a) against the discounted return that followed.

Loads a training checkpoint that kept its replay (``checkpoint.save_replay``, the default), takes the
newest complete episodes in that replay, runs the checkpoint's Q-network over each of them from the
episode's start (recurrent mode, the same inputs the loss reads), and compares, decision by decision:

* ``Q(s_t, a_t)``: the network's value of the action that was taken;
* the Monte-Carlo return that followed it, ``G_t = r_t + gamma**k_t G_{t+1}`` (``k_t`` primitives in
  decision ``t``, the loss's own discount; 0 after a termination). Episodes that ended on the time
  limit are left out (their return would need a bootstrap).

The returns are those of the behaviour policy (epsilon-greedy, with the weights of the time each
episode was collected), so a Q-function slightly above them is expected from a policy that improved;
a ratio far above 1 means the values are overestimated: the argmax then ranks actions by their
estimation error. Prints one line per checkpoint; the LAST stdout line is JSON.

Usage::

    .venv/bin/python studies/touch/value_calibration.py outputs/<run>/full outputs/<run>/no_force
    .venv/bin/python studies/touch/value_calibration.py outputs/<run>/full --episodes 500 --out /tmp/cal.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import sys
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import REPO, save_and_emit

DEFAULT_OUT = REPO / "results" / "touch" / "value_calibration.json"
"""Default output; the committed measurements are ``results/touch/value_calibration_<run>.json``."""


def episode_indices(storage) -> list[np.ndarray]:
    """Row indices of each complete episode in ``storage``, in time order, oldest episode first.

    Complete: its first stored decision starts the episode (``is_init``) and its last one
    terminated (not truncated, not cut off by the end of the buffer).
    """
    episode = storage["replay", "episode"].reshape(-1).numpy()
    step = storage["step_count"].reshape(-1).numpy()
    valid = storage["valid"].reshape(-1).numpy()
    is_init = storage["is_init"].reshape(-1).numpy()
    terminated = storage["next", "terminated"].reshape(-1).numpy()
    episodes = []
    for e in np.unique(episode):
        rows = np.where((episode == e) & valid)[0]
        rows = rows[np.argsort(step[rows], kind="stable")]
        if len(rows) and is_init[rows[0]] and terminated[rows[-1]]:
            episodes.append(rows)
    return episodes


def discounted_returns(reward: np.ndarray, macro_steps: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma**k_t G_{t+1}`` for one terminated episode (``G`` after the end is 0)."""
    out = np.zeros(len(reward))
    g = 0.0
    for t in range(len(reward) - 1, -1, -1):
        g = float(reward[t]) + gamma ** float(macro_steps[t]) * g
        out[t] = g
    return out


def calibrate(run: str, episodes: int) -> dict:
    """Q against the return that followed, over the newest ``episodes`` complete episodes of ``run``."""
    import torch
    from tensordict import TensorDict
    from torchrl.modules import set_recurrent_mode

    from velcro_rl.modules import build_q_network
    from velcro_rl.modules.config import QNetConfig
    from velcro_rl.utils.checkpoint import load_checkpoint
    from velcro_rl.utils.structured import to_dataclass

    torch.set_num_threads(1)
    state, ckpt = load_checkpoint(run)
    storage_dir = ckpt / "replay" / "buffer" / "storage"
    if not storage_dir.is_dir():
        raise SystemExit(f"{ckpt}: no replay was saved with this checkpoint (checkpoint.save_replay=false?)")
    cfg = state["config"]
    gamma = float(cfg["loss"]["gamma"])
    qnet = build_q_network(to_dataclass(QNetConfig, cfg["agent"]["qnet"]))
    qnet.load_state_dict(state["qnet"])
    qnet.eval()
    storage = TensorDict.load_memmap(storage_dir)
    rows_of = episode_indices(storage)[-episodes:]
    if not rows_of:
        raise SystemExit(f"{ckpt}: no complete episode in the replay")
    keys = [k for k in qnet.in_keys if k in storage.keys()]
    all_reward = storage["next", "reward"].reshape(-1).numpy()
    all_macro = storage["next", "macro_steps"].reshape(-1).numpy()
    q_taken, q_greedy, returns, first_q, first_return, last_q, last_return = [], [], [], [], [], [], []
    with torch.no_grad(), set_recurrent_mode(True):
        for rows in rows_of:
            index = torch.as_tensor(rows)
            td = TensorDict({k: storage[k][index] for k in keys}, batch_size=[len(rows)])
            values = qnet(td.unsqueeze(0))["action_value"][0]  # [T, A]
            taken = values[storage["action"][index].bool()].numpy()
            g = discounted_returns(all_reward[rows], all_macro[rows], gamma)
            q_taken.append(taken)
            q_greedy.append(values.max(-1).values.numpy())
            returns.append(g)
            first_q.append(taken[0])
            first_return.append(g[0])
            last_q.append(taken[-1])
            last_return.append(g[-1])
    q_taken, q_greedy, returns = (np.concatenate(x) for x in (q_taken, q_greedy, returns))
    rows = np.concatenate(rows_of)
    reward = float(all_reward[rows].mean())
    discount = float((gamma ** all_macro[rows].astype(np.float64)).mean())
    end_rate = len(rows_of) / len(rows)
    return {
        "run": str(run),
        "checkpoint_step": int(state.get("counters", {}).get("frames", -1)),
        "obs": cfg["env"]["obs"],
        "gamma": gamma,
        "episodes": len(rows_of),
        "decisions": int(len(returns)),
        "mean_q_taken": float(q_taken.mean()),
        "mean_q_greedy": float(q_greedy.mean()),
        "mean_return": float(returns.mean()),
        "ratio_q_to_return": float(q_taken.mean() / max(returns.mean(), 1e-9)),
        "first_decision_mean_q": float(np.mean(first_q)),
        "first_decision_mean_return": float(np.mean(first_return)),
        "mean_abs_error": float(np.abs(q_taken - returns).mean()),
        # the last decision of each episode (the hold lost or the strip peeled): its return is its reward
        "terminal_mean_q": float(np.mean(last_q)),
        "terminal_mean_return": float(np.mean(last_return)),
        # fixed points of V = r + gamma^k (1 - p) V at the replay's mean reward r, mean discount and
        # end rate p per decision: the mean of the targets (what an L2 fit converges to) and what a fit
        # that ignores the ends converges to (a median, when ends are rarer than one target in two)
        "mean_reward_per_decision": reward,
        "episode_end_rate_per_decision": end_rate,
        "fixed_point_with_ends": reward / (1.0 - discount * (1.0 - end_rate)),
        "fixed_point_without_ends": reward / (1.0 - discount),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories or checkpoint directories (with replay)")
    parser.add_argument("--episodes", type=int, default=500, help="newest complete episodes per run")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    rows = []
    for run in args.runs:
        r = calibrate(run, args.episodes)
        rows.append(r)
        print(f"{run}: {r['obs']}, {r['episodes']} episodes / {r['decisions']} decisions: mean Q(s,a) "
              f"{r['mean_q_taken']:.1f}, mean return {r['mean_return']:.1f} (ratio {r['ratio_q_to_return']:.2f}); "
              f"first decision Q {r['first_decision_mean_q']:.1f} vs return {r['first_decision_mean_return']:.1f}; "
              f"last decision Q {r['terminal_mean_q']:.1f} vs return {r['terminal_mean_return']:.1f}; fixed point "
              f"{r['fixed_point_with_ends']:.1f} with the episode ends, {r['fixed_point_without_ends']:.1f} without")
    save_and_emit(args.out, {"benchmark": "value_calibration", "runs": rows})


if __name__ == "__main__":
    main()
