"""velcro-rl's parts on another task: multi-step recurrent Q-learning on Gymnasium's CartPole-v1.

A plain TorchRL script (no Hydra, no velcro simulator) that reuses three of velcro-rl's modules:

* :class:`velcro_rl.envs.transforms.MacroActionTransform`: one decision repeats its action up to
  ``tau`` times while the feedback is "weak" (here the displacement rule on the cart's state: keep
  pushing while the state still moves by at least ``delta``), and returns every step's observation
  stacked as a ``[tau, 4]`` sequence with a mask;
* :class:`velcro_rl.modules.TactileEncoder`: the LSTM-then-MLP encoder of that variable-length
  sequence (in velcro-rl it reads the 30 Hz fingertip forces);
* :class:`velcro_rl.objectives.SequenceDQNLoss` with :class:`velcro_rl.training.replay.SequenceReplay`:
  double DQN on ``[B, T]`` slices from the stored LSTM state, with ``gamma ** k`` per macro-step.

Run ``python examples/macro_drqn_cartpole.py --frames 20000`` to train (a few minutes on a CPU; the
greedy return climbs from ~10 toward the 500 limit); the CI test runs it with a tiny budget. The last
stdout line is JSON with the greedy evaluation return, the mean TD loss of the first and the last 10
updates, and the decisions by the number of steps their action was repeated.
"""

from __future__ import annotations

import argparse
import json

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import (
    Compose,
    GymEnv,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import LSTMModule, QValueModule, set_recurrent_mode
from torchrl.objectives import HardUpdate

from velcro_rl.envs.transforms import MacroActionTransform
from velcro_rl.modules import TactileEncoder
from velcro_rl.modules.config import ExplorationConfig
from velcro_rl.modules.exploration import build_exploration
from velcro_rl.objectives import SequenceDQNLoss
from velcro_rl.training.replay import ReplayConfig, SequenceReplay

OBS = "observation"


def make_env(tau: int, seed: int) -> TransformedEnv:
    """CartPole with macro-actions: ``observation`` becomes ``[tau, 4]`` plus ``tactile_mask``."""
    env = TransformedEnv(
        GymEnv("CartPole-v1"),
        Compose(
            # first transform: it steps the base env itself
            MacroActionTransform(tau=tau, stop_rule="displacement", delta=0.05, displacement_fraction=1.0,
                                 tactile_key=OBS, position_key=OBS),
            InitTracker(),
            StepCounter(),
            RewardSum(),
        ),
    )
    env.set_seed(seed)
    return env


def make_q_network(actions: int, hidden: int = 64) -> TensorDictSequential:
    """TactileEncoder over the macro-step's observations -> LSTM over decisions -> Q-values."""
    encoder = TactileEncoder(channels=4, lstm_hidden=hidden, hidden=hidden, feature_dim=hidden,
                             in_keys=(OBS, "tactile_mask"), out_key="z")
    memory = LSTMModule(input_size=hidden, hidden_size=hidden, in_keys=["z", "h", "c", "is_init"],
                        out_keys=["memory", ("next", "h"), ("next", "c")])
    head = TensorDictModule(nn.Linear(hidden, actions), in_keys=["memory"], out_keys=["action_value"])
    return TensorDictSequential(encoder, memory, head, QValueModule(action_space="one_hot"))


def greedy_return(env: TransformedEnv, policy, episodes: int, max_steps: int) -> float:
    """Mean undiscounted return of the greedy policy (each episode a rollout of macro-steps)."""
    returns = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            data = env.rollout(max_steps, policy)
            returns.append(float(data["next", "reward"].sum()))
    return sum(returns) / len(returns)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20_000, help="decisions to collect")
    ap.add_argument("--tau", type=int, default=2, help="largest number of steps per decision")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=5)
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    env = make_env(args.tau, args.seed)
    qnet = make_q_network(env.action_spec.shape[-1])
    env.append_transform(qnet[1].make_tensordict_primer())  # the decision LSTM's stored state
    qnet(env.reset())  # materialise shapes
    policy, schedule = build_exploration(
        qnet, ExplorationConfig(schedule="linear", eps_init=1.0, eps_end=0.05, annealing_frames=args.frames // 2,
                                action_dim=env.action_spec.shape[-1]))
    loss = SequenceDQNLoss(qnet, gamma=0.99, double_dqn=True)
    target = HardUpdate(loss, value_network_update_interval=200)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    replay = SequenceReplay(ReplayConfig(capacity=max(args.frames, 100), slice_len=8, batch_size=32))
    collector = Collector(env, policy, frames_per_batch=50, total_frames=args.frames)

    frames, losses, macro_steps = 0, [], torch.zeros(args.tau + 1, dtype=torch.long)
    for batch in collector:
        frames += batch.numel()
        macro_steps += torch.bincount(batch["next", "macro_steps"].flatten(), minlength=args.tau + 1)
        schedule.step(frames=batch.numel())
        replay.extend(batch)
        if len(replay) >= 200:
            for _ in range(4):
                with set_recurrent_mode(True):
                    out = loss(replay.sample())
                optim.zero_grad()
                out["loss"].backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
                optim.step()
                target.step()
                losses.append(out["loss"].item())
        collector.update_policy_weights_()
    collector.shutdown()

    result = {"example": "macro_drqn_cartpole", "frames": frames, "updates": len(losses),
              "final_loss": losses[-1] if losses else None,
              # mean TD loss of the first and the last 10 updates
              "loss_start": sum(losses[:10]) / len(losses[:10]) if losses else None,
              "loss_end": sum(losses[-10:]) / len(losses[-10:]) if losses else None,
              # decisions by the number of steps their action was repeated (1 .. tau)
              "macro_steps": {k: int(n) for k, n in enumerate(macro_steps.tolist()) if n},
              "greedy_return": greedy_return(env, qnet, args.eval_episodes, 500)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
