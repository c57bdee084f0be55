"""What the quarter-turn symmetry (``agent.qnet.symmetry=c4``) costs the Q-network, side by side.

Times, for the default training network (``conf/train.yaml``: tactile encoder 64 / 128) with and
without the symmetry, on one thread:

* ``update``: one learner step as the trainer makes it: the loss (online and target passes over a
  ``[batch, slice_len]`` slice in recurrent mode), its backward pass and the optimiser step;
* ``act``: one collection step (one env, step mode), what the collector's policy does per decision.

The slices are synthetic (random values) with the tactile history of a one-primitive decision (15 valid
samples of ``tau * 15``), which is what the multi-step agent mostly makes (1.09 primitives per decision,
README). Rounds alternate between the two networks; medians over ``--repeats`` rounds.

Usage::

    .venv/bin/python benchmarks/symmetry_cost.py [--repeats 20]

The last stdout line is a JSON object: ``update_ms`` and ``act_ms`` per network and their ratios.
"""

from __future__ import annotations

import argparse
import statistics
import time

import _common  # noqa: F401  (puts the repository on sys.path)
import torch
from _learner import synthetic_slices

from velcro_rl.modules import QNetConfig, build_q_network
from velcro_rl.objectives import DQNConfig, make_loss


def _network(symmetry: str):
    torch.manual_seed(0)
    return build_q_network(QNetConfig(tactile_lstm_hidden=64, tactile_hidden=128, symmetry=symmetry))


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1000.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--batch", type=int, default=32, help="slices per update (conf/train.yaml)")
    p.add_argument("--slice-len", type=int, default=4, help="decisions per slice (the replay's default)")
    p.add_argument("--tau", type=int, default=8)
    args = p.parse_args()
    torch.set_num_threads(1)

    setups = {}
    for symmetry in ("none", "c4"):
        net = _network(symmetry)
        loss, _ = make_loss(net, DQNConfig(n_step=4))
        optim = torch.optim.RMSprop(loss.parameters(), lr=1e-4)
        slices = synthetic_slices(net, (args.batch, args.slice_len), args.tau)
        step = synthetic_slices(net, (), args.tau)

        def update(loss=loss, optim=optim, slices=slices):
            optim.zero_grad()
            loss(slices.clone())["loss"].backward()
            optim.step()

        def act(net=net, step=step):
            with torch.no_grad():
                net(step.clone())

        update(), act()  # warm-up
        setups[symmetry] = {"update": update, "act": act}

    times = {s: {"update": [], "act": []} for s in setups}
    for _ in range(args.repeats):
        for symmetry, fns in setups.items():
            times[symmetry]["update"].append(_timed(fns["update"]))
            times[symmetry]["act"].append(statistics.median(_timed(fns["act"]) for _ in range(5)))
    result = {"benchmark": "symmetry_cost", "repeats": args.repeats, "batch": args.batch,
              "slice_len": args.slice_len, "tau": args.tau, "machine": _common.machine_info()}
    for symmetry in setups:
        for what in ("update", "act"):
            result[f"{what}_ms_{symmetry}"] = round(statistics.median(times[symmetry][what]), 2)
    for what in ("update", "act"):
        result[f"{what}_ratio_c4_over_none"] = round(result[f"{what}_ms_c4"] / result[f"{what}_ms_none"], 2)
        print(f"{what:7s} none {result[f'{what}_ms_none']:8.2f} ms   c4 {result[f'{what}_ms_c4']:8.2f} ms   "
              f"ratio {result[f'{what}_ratio_c4_over_none']:.2f}")
    _common.emit_json(result)


if __name__ == "__main__":
    main()
