"""What one learner update of the default full agent costs, with the tactile rows grouped by exact
valid length (``TactileSequenceNet.exact_groups``, the default) against the sorted buckets used
before 2026-12-24 (``exact_groups=0``), side by side. (The change's other part, no sort of the
samples when the valid ones are already in front, is in both: this isolates the grouping.)

One update as the trainer makes it (``Learner.update``): the loss over a ``[batch, slice_len]``
slice in recurrent mode (the online and the target network, each over ``slice_len + 1`` decisions),
its backward pass, the Adam step and the target updater's step; one thread. The slices are
synthetic (random values) but their tactile histories have the valid lengths of real training:
``15 k`` samples for a decision of ``k`` primitives, ``k`` drawn from ``--primitives`` (a histogram of
``k = 1..tau``; the default is the one measured below) or from a saved replay (``--replay``).

The default histogram: the ``("next", "macro_steps")`` of the decisions in the replay of the obs=full
run of ``scripts/touch_solo.sh solo2_s1 1 60 loss.loss=l2`` at its end (2026-12-24; the last 50,000
decisions of 225,200): 96.4 % of the decisions are one primitive, 1.5 % the full ``tau = 8`` (at its
10-minute checkpoint, still exploring more: 92.2 % and 1.5 %).

Rounds alternate between the two groupings; medians over ``--repeats`` rounds of the process CPU time
(which a busy machine inflates less than the wall time) and of the wall time. The features of both
groupings are compared too (they must agree: the grouping is for speed only).

Usage::

    .venv/bin/python benchmarks/learner_update.py [--repeats 30] [--replay outputs/<run>/checkpoints/<ckpt>/replay]

The last stdout line is a JSON object: ``update_cpu_ms`` and ``update_wall_ms`` per grouping, their
ratios (``exact`` over ``buckets``), the lengths used and ``max_feature_difference``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import _common  # noqa: F401  (puts the repository on sys.path)
import torch
from _learner import synthetic_slices
from torchrl.modules import set_recurrent_mode

from velcro_rl.modules import QNetConfig, TactileSequenceNet, build_q_network
from velcro_rl.objectives import DQNConfig, make_loss

MEASURED_PRIMITIVES = (0.9644, 0.0108, 0.0044, 0.0021, 0.0014, 0.0012, 0.0011, 0.0147)
"""Share of decisions with k = 1..8 primitives in a real training replay (see the module docstring)."""

GROUPINGS = {"exact": TactileSequenceNet().exact_groups, "buckets": 0}
"""``exact_groups`` per grouping: the encoder's default, and 0 (always the sorted buckets)."""


def replay_histogram(path: Path, tau: int) -> list[float]:
    """Share of the stored decisions with ``k = 1..tau`` primitives, from a saved replay directory
    (``<checkpoint>/replay``: its storage is read as memory maps, not loaded)."""
    from tensordict import TensorDict

    storage = TensorDict.load_memmap(path / "buffer" / "storage")
    valid = storage.get("valid").reshape(-1).bool()
    k = storage.get(("next", "macro_steps")).reshape(-1)[valid]
    counts = torch.bincount(k.clamp(1, tau), minlength=tau + 1)[1:].double()
    return (counts / counts.sum()).tolist()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--batch", type=int, default=32, help="slices per update (conf/train.yaml)")
    p.add_argument("--slice-len", type=int, default=4, help="decisions per slice (the replay's default)")
    p.add_argument("--tau", type=int, default=8)
    p.add_argument("--primitives", type=float, nargs="+", default=list(MEASURED_PRIMITIVES),
                   help="share of decisions with k = 1, 2, ... primitives")
    p.add_argument("--replay", type=Path, help="take the shares from this saved replay directory instead")
    args = p.parse_args()
    torch.set_num_threads(1)

    shares = replay_histogram(args.replay, args.tau) if args.replay else args.primitives
    if len(shares) > args.tau or min(shares) < 0 or sum(shares) <= 0:
        raise SystemExit(f"--primitives: at most tau={args.tau} non-negative shares, not all zero")
    torch.manual_seed(0)
    net = build_q_network(QNetConfig(tactile_lstm_hidden=64, tactile_hidden=128))  # conf/train.yaml
    loss, updater = make_loss(net, DQNConfig(n_step=4, hard_period=100, loss="l2"))
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-4)
    lead = (args.batch, args.slice_len)
    draw = torch.Generator().manual_seed(2)
    k = torch.multinomial(torch.tensor(shares, dtype=torch.double), args.batch * args.slice_len, True,
                          generator=draw) + 1
    slices = synthetic_slices(net, lead, args.tau, primitives=k)
    encoders = [m for m in net.modules() if isinstance(m, TactileSequenceNet)]

    def use(grouping: str) -> None:
        for encoder in encoders:
            encoder.exact_groups = GROUPINGS[grouping]

    def update() -> tuple[float, float]:
        wall, cpu = time.perf_counter(), time.process_time()
        with set_recurrent_mode(True):
            out = loss(slices.clone())
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        optimizer.step()
        updater.step()
        return 1000 * (time.process_time() - cpu), 1000 * (time.perf_counter() - wall)

    features = {}
    for grouping in GROUPINGS:  # before any update changes the weights
        use(grouping)
        with torch.no_grad():
            features[grouping] = encoders[0](slices["tactile"], slices["tactile_mask"])
    for grouping in GROUPINGS:
        use(grouping)
        update(), update()  # warm-up
    times = {g: {"cpu": [], "wall": []} for g in GROUPINGS}
    for _ in range(args.repeats):
        for grouping in GROUPINGS:
            use(grouping)
            cpu, wall = update()
            times[grouping]["cpu"].append(cpu)
            times[grouping]["wall"].append(wall)
    result = {"benchmark": "learner_update", "repeats": args.repeats, "batch": args.batch,
              "slice_len": args.slice_len, "tau": args.tau, "primitive_shares": [round(s, 4) for s in shares],
              "primitives_drawn": torch.bincount(k, minlength=args.tau + 1)[1:].tolist(),
              "max_feature_difference": float((features["exact"] - features["buckets"]).abs().max()),
              "machine": _common.machine_info()}
    for grouping in GROUPINGS:
        for clock in ("cpu", "wall"):
            result[f"update_{clock}_ms_{grouping}"] = round(statistics.median(times[grouping][clock]), 2)
    for clock in ("cpu", "wall"):
        ratio = result[f"update_{clock}_ms_exact"] / result[f"update_{clock}_ms_buckets"]
        result[f"update_{clock}_ratio_exact_over_buckets"] = round(ratio, 3)
        print(f"update ({clock}): exact groups {result[f'update_{clock}_ms_exact']:7.2f} ms   sorted buckets "
              f"{result[f'update_{clock}_ms_buckets']:7.2f} ms   ratio {ratio:.3f}")
    print(f"max feature difference {result['max_feature_difference']:.2e}")
    _common.emit_json(result)


if __name__ == "__main__":
    main()
