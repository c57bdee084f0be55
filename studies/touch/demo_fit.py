"""How well does the agent's Q-network fit GeomGreedy's demonstrations, from its own inputs?

Records ``--demos`` repeat-aware GeomGreedy peels (the demonstrator of ``demo.*``) through the agent's
case-2, tau-8 TorchRL env (the run's demonstration seed), keeps the last ``--held`` for held-out
agreement, and trains the default Q-network (small tactile encoder) on the rest:

* ``--objective margin``: DQfD's large-margin loss alone (Adam, 4 episodes per update): can the
  network imitate the demonstrator at all, with (``--obs full``) and without (``--obs no_force``) touch?
* ``--objective dqfd``: the training app's pre-training loss, TD (4-step targets, a target copy every
  100 updates) plus the margin, RMSProp, 2 episodes per update, for each ``--grid`` pair
  ``lr:margin_weight``.

``--pool-tactile`` (a probe of the next lever, not a library option): the tactile encoder's MLP also
gets the mean of each tactile channel over the decision's valid samples, beside the LSTM summary,
so a linear layer can form the tab's net load directly.

Prints the greedy agreement with the demonstrator on the training and held-out episodes every 250
updates, then one JSON line.

    python studies/touch/demo_fit.py --objective margin --obs full
    python studies/touch/demo_fit.py --objective dqfd --grid 1e-4:1 1e-3:1 1e-4:10
    python studies/touch/demo_fit.py --objective margin --obs full --tactile-basis net_grip
"""

from __future__ import annotations

import argparse
import json
import time

import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))  # the shared script helpers (_common.py)
from _common import machine_info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objective", choices=("margin", "dqfd"), default="margin")
    ap.add_argument("--obs", choices=("full", "no_force"), default="full")
    ap.add_argument("--demos", type=int, default=24)
    ap.add_argument("--held", type=int, default=4)
    ap.add_argument("--updates", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=1e-3, help="margin objective's Adam learning rate")
    ap.add_argument("--pool-tactile", action="store_true",
                    help="feed the per-channel mean of the tactile samples beside the LSTM summary")
    ap.add_argument("--tactile-basis", choices=("fingers", "net_grip"), default="fingers",
                    help="env.tactile_basis of the recording env (what the network reads)")
    ap.add_argument("--grid", nargs="*", default=["1e-4:1", "1e-3:1", "1e-4:10"],
                    help="dqfd objective: lr:margin_weight pairs")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from velcro_rl.envs.torchrl_env import EnvConfig, make_env
    from velcro_rl.modules import build_q_network
    from velcro_rl.modules.config import QNetConfig
    from velcro_rl.modules.tactile import TactileSequenceNet
    from velcro_rl.objectives import make_loss
    from velcro_rl.objectives.config import DQNConfig
    from velcro_rl.training.demonstrations import (
        DEMO_SEED_OFFSET,
        collect_demonstrations,
    )

    if args.pool_tactile:
        def pooled_forward(self, tactile, mask):
            m = mask.unsqueeze(-1).to(tactile.dtype)
            pooled = (tactile * m).sum(-2) / m.sum(-2).clamp(min=1.0)
            return self.mlp(torch.cat([self.summary(tactile, mask), pooled], -1))

        TactileSequenceNet.forward = pooled_forward  # this process only

    def qnet():
        torch.manual_seed(0)
        q = build_q_network(QNetConfig(use_tactile=args.obs != "no_force", tactile_lstm_hidden=64,
                                       tactile_hidden=128))
        if args.pool_tactile:
            for module in q.modules():
                if isinstance(module, TactileSequenceNet):
                    first = module.mlp[0]
                    channels = module.lstm.input_size
                    module.mlp[0] = torch.nn.Linear(first.in_features + channels, first.out_features)
        return q

    env = make_env(EnvConfig(name="case2", seed=DEMO_SEED_OFFSET, tau=8, obs=args.obs,
                             tactile_basis=args.tactile_basis, task_kwargs={"privileged": True}),
                   policy_primers=[qnet().make_primer()])
    t0 = time.monotonic()
    demos = collect_demonstrations(env, args.demos)
    env.close()
    n_train = args.demos - args.held
    train, held = demos.episodes[:n_train], demos.episodes[n_train:]
    actions = demos.episodes["action"][demos.episodes["valid"]].argmax(-1)
    shares = torch.bincount(actions, minlength=6).float().div(len(actions)).tolist()
    print(f"recorded {len(demos)} demonstrations ({demos.decisions} decisions) in {time.monotonic() - t0:.0f} s; "
          f"action shares {[round(s, 2) for s in shares]}", flush=True)

    settings = ([(args.lr, 1.0)] if args.objective == "margin"
                else [tuple(float(x) for x in g.split(":")) for g in args.grid])
    rows = []
    for lr, weight in settings:
        q = qnet()
        loss, target = make_loss(q, DQNConfig(n_step=4, hard_period=100), expert_margin=3.0, expert_weight=weight)
        if args.objective == "margin":
            # the margin term alone, with its graph (the loss module reports it detached)
            original = loss._margin_loss

            def keep(*a, original=original):
                value, agreement = original(*a)
                loss._kept_margin = value
                return value, agreement

            loss._margin_loss = keep
            opt, rows_per_update = torch.optim.Adam(loss.parameters(), lr=lr), 4
        else:
            opt, rows_per_update = torch.optim.RMSprop(loss.parameters(), lr=lr), 2
        curve, t1 = [], time.monotonic()
        for u in range(args.updates + 1):
            if u % 250 == 0:
                with torch.no_grad():
                    a_train = float(loss(train.clone())["expert_agreement"])
                    a_held = float(loss(held.clone())["expert_agreement"])
                curve.append({"updates": u, "train": round(a_train, 3), "held_out": round(a_held, 3)})
                print(f"lr {lr:g} margin weight {weight:g} update {u}: agreement train {a_train:.3f} "
                      f"held-out {a_held:.3f} ({time.monotonic() - t1:.0f} s)", flush=True)
            out = loss(train[torch.randint(n_train, (rows_per_update,))].clone())
            value = loss._kept_margin if args.objective == "margin" else out["loss"]
            opt.zero_grad()
            value.backward()
            if args.objective == "dqfd":
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
            opt.step()
            if args.objective == "dqfd":
                target.step()
        rows.append({"lr": lr, "margin_weight": weight, "curve": curve})
    print(json.dumps({"benchmark": "demo_fit", "objective": args.objective, "obs": args.obs,
                      "pool_tactile": bool(args.pool_tactile), "tactile_basis": args.tactile_basis, "demos": len(demos),
                      "held_out": args.held, "decisions": demos.decisions, "action_shares": shares, "rows": rows,
                      "machine": machine_info()}))


if __name__ == "__main__":
    main()
