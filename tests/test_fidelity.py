"""The README's fidelity claims, small enough for CI: geom-greedy peels test geometries of every case,
and the tactile void (moves that meet no resistance) grows with the peeled fraction."""

from __future__ import annotations

import numpy as np
import pytest

from velcro_rl.baselines import GeomGreedy
from velcro_rl.envs import Geometry, load, spec, test_set
from velcro_rl.envs.transforms import DEFAULT_FORCE_THRESHOLD


@pytest.mark.parametrize("case", [1, 2, 3])
def test_geom_greedy_peels_the_first_test_geometries_of_every_case(case):
    for index in range(2):
        env = load(test_set(case)[index], privileged=True)
        policy, ts, n = GeomGreedy(), env.reset(), 0
        while not ts.last():
            ts = env.step(policy(ts))
            n += 1
        assert env.task.outcome == spec.Outcome.SUCCESS, (case, index, env.task.outcome)
        assert 40 <= n <= 120, (case, index, n)


def _weak_share(eta: float, thetas=(20.0, 45.0, 70.0, 110.0, 135.0, 160.0), primitives: int = 2) -> float:
    """Share of primitives whose peak net force stays below the macro-action threshold, over straight
    pulls at angles theta (in the strip's vertical plane, 0 = along the surface toward the attached
    part) after the first ``eta`` of the strip was detached (fidelity.py's void map, coarse)."""
    weak = total = 0
    for theta in thetas:
        env = load(Geometry("flat"), seed=0)
        env.reset()
        physics = env.physics
        rows = physics.params.rows
        physics.strip.attached[: int(round(eta * 36)) * rows] = False
        th = np.radians(theta)
        direction = np.array([np.cos(th), 0.0, np.sin(th)])
        for _ in range(primitives):
            physics.begin_move(env.task.params.delta * direction, env.task.params.steps_per_action)
            physics.step(env.task.params.steps_per_action)
            t = np.asarray(physics.tactile_samples).reshape(-1, 12)
            peak = np.linalg.norm(t[:, 0:3] + t[:, 6:9], axis=1).max()
            weak += peak < DEFAULT_FORCE_THRESHOLD
            total += 1
            if not physics.holding():
                break
    return weak / total


def test_the_tactile_void_grows_with_the_peeled_fraction():
    shares = [_weak_share(eta) for eta in (0.0, 0.3, 0.6)]
    # measured 2026-12-15: 0.25, 0.67, 0.67 (the attached strip resists all but the pushes along it)
    assert shares[0] <= 0.3, shares
    assert shares[1] >= shares[0] + 0.2 and shares[2] >= shares[1], shares
