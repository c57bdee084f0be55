"""The tactile estimator's boundary estimate as a learned agent's extra input (velcro_rl.baselines.boundary_input),
on the real simulator."""

from __future__ import annotations

import numpy as np
import pytest

from velcro_rl.baselines.boundary_input import BOUNDARY_ESTIMATE, load
from velcro_rl.baselines.tactile_greedy import TactileGreedy
from velcro_rl.envs import load as load_simulator
from velcro_rl.envs import spec, test_set
from velcro_rl.modules import QNetConfig, build_q_network

GEOMETRY = test_set(2)[3]


def test_the_estimate_is_tactile_greedys_and_nothing_else_changes():
    """Driven by tactile-greedy, the wrapped env's estimate at every step is the one tactile-greedy made
    from the same observation (point relative to the gripper), and the plain env's episode is unchanged."""
    plain, wrapped = load_simulator(GEOMETRY, seed=1), load(GEOMETRY, seed=1)
    assert BOUNDARY_ESTIMATE in wrapped.observation_spec() and BOUNDARY_ESTIMATE not in plain.observation_spec()
    policy = TactileGreedy()
    a, b = plain.reset(), wrapped.reset()
    steps = 0
    while True:
        for key in a.observation:
            assert np.array_equal(a.observation[key], b.observation[key]), (steps, key)
        assert (a.reward, a.discount, a.step_type) == (b.reward, b.discount, b.step_type)
        if a.last():
            break
        action = policy(a)
        mine = policy.last_estimate
        estimate = b.observation[BOUNDARY_ESTIMATE]
        np.testing.assert_allclose(estimate[:3] + b.observation[spec.POSITION][:3], mine[spec.BOUNDARY_POINT],
                                   atol=1e-6)
        np.testing.assert_allclose(estimate[3:6], mine[spec.BOUNDARY_NORMAL], atol=1e-6)
        np.testing.assert_allclose(estimate[6:], mine[spec.BOUNDARY_DIRECTION], atol=1e-6)
        a, b = plain.step(action), wrapped.step(action)
        steps += 1
    assert steps > 20 and plain.task.outcome == spec.Outcome.SUCCESS  # a real episode: tactile-greedy peels it


def test_a_run_trains_on_the_estimate_and_evaluates_through_its_own_loader(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from velcro_rl import pretrained
    from velcro_rl.evaluation.runner import evaluate_checkpoint

    root = Path(__file__).resolve().parents[1]
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "velcro_rl.train", "experiment=smoke", "logger=none", "env=case2",
                           "env_factory=velcro_rl.baselines.boundary_input:load", "agent.qnet.use_boundary_estimate=true",
                           "train.total_frames=40", "eval.episodes=1", "train.progress=false", f"hydra.run.dir={run}"],
                          cwd=root, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    agent = pretrained.load(run)
    assert BOUNDARY_ESTIMATE in agent.qnet.in_keys
    geometries = test_set(2)[:2]
    app, _ = evaluate_checkpoint(run, geometries)  # the checkpoint's env_factory, as the evaluate app
    mine = agent.evaluate(geometries)  # the agent's own loader by default
    assert [r.to_dict() for r in mine] == [r.to_dict() for r in app] and all(r.decisions > 0 for r in mine)


def test_what_the_estimate_cannot_be_combined_with_is_refused():
    with pytest.raises(ValueError, match="grasp_frame=True turns them"):
        load(GEOMETRY, grasp_frame=True)
    with pytest.raises(ValueError, match="use_boundary_estimate with symmetry=c4"):
        QNetConfig(use_boundary_estimate=True, symmetry="c4")
    net = build_q_network(QNetConfig(use_boundary_estimate=True))
    assert BOUNDARY_ESTIMATE in net.in_keys and BOUNDARY_ESTIMATE not in build_q_network(QNetConfig()).in_keys
