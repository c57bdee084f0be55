"""Epsilon-z-greedy exploration (``exploration.repeat_mu > 0``): held random primitives, their durations,
resets, greedy evaluation, and a training iteration on the real simulator."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

import velcro_rl.training.config  # noqa: F401
from velcro_rl.modules import ExplorationConfig, build_exploration
from velcro_rl.modules.exploration import TemporallyExtendedEGreedy

CONF = str(Path(__file__).resolve().parents[1] / "conf")
GREEDY = 4  # the greedy policy below always answers +z


def _steps(module, n, envs=1, reset_every=None):
    """Actions chosen over ``n`` decisions of ``envs`` envs whose greedy action is always +z."""
    out = []
    for t in range(n):
        td = TensorDict({"action": torch.nn.functional.one_hot(torch.full((envs,), GREEDY), 6),
                         "is_init": torch.full((envs, 1), reset_every is not None and t % reset_every == 0)},
                        batch_size=[envs])
        out.append(module(td)["action"].argmax(-1))
    return torch.stack(out)  # [n, envs]


def _runs(actions):
    runs, length = [], 1
    for a, b in zip(actions[:-1].tolist(), actions[1:].tolist()):
        if a == b:
            length += 1
        else:
            runs.append(length)
            length = 1
    return runs


def test_random_primitives_are_held_for_zeta_distributed_durations():
    torch.manual_seed(0)
    m = TemporallyExtendedEGreedy(6, mu=2.0, max_repeat=20)
    m.eps.fill_(1.0)
    actions = _steps(m, 6000)[:, 0]
    # P(n) ~ n^-2 on 1..20 has mean H_20 / sum(n^-2) = 2.25 decisions; two draws of the same primitive
    # in a row merge into one run (1 in 6), so the observed runs are longer: 2.25 * 6 / 5 = 2.70.
    runs = _runs(actions)
    assert 2.45 < sum(runs) / len(runs) < 2.95
    counts = torch.bincount(actions, minlength=6).float() / len(actions)
    assert float((counts - 1 / 6).abs().max()) < 0.04  # every primitive, uniformly


def test_plain_epsilon_greedy_has_no_such_runs():
    """The same statistic on TorchRL's one-decision EGreedyModule: runs of 1.2 (the check can fail)."""
    torch.manual_seed(0)
    policy, schedule = build_exploration(lambda td: td, ExplorationConfig(schedule="constant", eps_init=1.0))
    runs = _runs(_steps(policy.module[1], 6000)[:, 0])
    assert sum(runs) / len(runs) < 1.3


def test_eps_zero_is_greedy_and_evaluation_is_untouched():
    m = TemporallyExtendedEGreedy(6)
    m.eps.fill_(0.0)
    assert bool((_steps(m, 200, envs=3) == GREEDY).all())
    m.eps.fill_(1.0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert bool((_steps(m, 200, envs=3) == GREEDY).all())


def test_a_reset_ends_the_repetition_and_envs_are_independent():
    torch.manual_seed(1)
    m = TemporallyExtendedEGreedy(6, mu=0.01, max_repeat=20)  # nearly uniform durations: long runs
    m.eps.fill_(1.0)
    held = _steps(m, 3000, envs=2)
    assert sum(_runs(held[:, 0])) / len(_runs(held[:, 0])) > 6
    assert not torch.equal(held[:, 0], held[:, 1])
    m2 = TemporallyExtendedEGreedy(6, mu=0.01, max_repeat=20)
    m2.eps.fill_(1.0)
    reset = _steps(m2, 3000, reset_every=1)[:, 0]  # every decision starts an episode
    assert sum(_runs(reset)) / len(_runs(reset)) < 1.3


def test_the_schedule_drives_it_and_bad_values_are_refused():
    policy, schedule = build_exploration(lambda td: td, ExplorationConfig(repeat_mu=2.0))
    module = policy.module[1]
    assert isinstance(module, TemporallyExtendedEGreedy)
    schedule.step(episodes=10_000)
    assert abs(float(module.eps) - 0.05) < 1e-3
    with pytest.raises(ValueError, match="repeat_mu"):
        ExplorationConfig(repeat_mu=-1.0)


@pytest.mark.timeout(600)
def test_trains_on_the_real_simulator_with_asynchronous_collection(tmp_path):
    """exploration.repeat_mu=2 through the collector worker (its eps arrives with the weights)."""
    from velcro_rl.train import train

    from tiny_training import TINY_REAL

    overrides = [*TINY_REAL, "exploration.repeat_mu=2.0"]
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=overrides)
    summary = train(cfg, run_dir=tmp_path)
    assert summary["counters"]["frames"] == 20 and summary["counters"]["updates"] >= 1
