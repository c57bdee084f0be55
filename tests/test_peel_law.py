"""The peel law of ``studies/mechanics/open_loop_law.py`` and the simulator's blind straight pulls.

The law: a straight pull along ``d`` from the start peels a level strip when ``d . t`` exceeds
``sqrt(F90 / (2 H))`` (``t`` along the strip toward the attached part, ``H`` the pinch's hold), and
not otherwise, whatever its azimuth. The simulator tests use the task's defaults, whose F90 and hold
are committed in ``results/mechanics/peel_test.json`` (25.3 N and 159.6 N: the threshold is 0.28).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))  # _common.py
sys.path.insert(0, str(REPO / "studies" / "mechanics"))

from open_loop_law import required_pull, steady_peels, threshold, uniform_hemisphere  # noqa: E402

LEVEL = {"kind": "flat", "offset": [0.0, 0.0, 0.0], "euler": [0.0, 0.0, 0.0], "radius": 1.0}


def _pull(alpha_deg: float, azimuth_deg: float) -> np.ndarray:
    """World direction ``alpha`` from the level strip's normal (+z), ``azimuth`` from its +x."""
    a, z = math.radians(alpha_deg), math.radians(azimuth_deg)
    return np.array([math.sin(a) * math.cos(z), math.sin(a) * math.sin(z), math.cos(a)])


def test_the_threshold_is_the_steady_pull_at_the_hold():
    c = threshold(25.0, 160.0)
    # a pull with d.t = c settles at cos(theta) = 1 - 2 c^2, where F90 / (1 - cos theta) is the hold
    assert 25.0 / (2 * c * c) == pytest.approx(160.0)
    with pytest.raises(ValueError, match="positive"):
        threshold(25.0, 0.0)


def test_the_law_counts_only_the_pull_along_the_strip():
    c = 0.28
    lateral_in = _pull(80, 60)    # 60 degrees to the side, d.t = 0.49
    lateral_out = _pull(80, 80)   # 80 degrees to the side, d.t = 0.17
    away = _pull(45, 180)         # back over the handle
    lift = _pull(0, 0)
    verdicts = steady_peels(np.stack([lateral_in, lateral_out, away, lift]), LEVEL, c)
    assert verdicts.tolist() == [True, False, False, False]


def test_uniform_pulls_peel_a_level_strip_at_one_minus_c_over_two():
    """Archimedes: d.t of a uniform direction on the upper hemisphere is uniform on [-1, 1]."""
    d = uniform_hemisphere(200_000, np.random.default_rng(1))
    for c in (0.2, 0.28, 0.45):
        assert steady_peels(d, LEVEL, c).mean() == pytest.approx((1 - c) / 2, abs=0.005)


def test_the_finite_strip_pull_tends_to_the_steady_one_on_a_long_strip():
    """The tab starts 2.7 cm above the handle end, so the flap starts near 90 degrees and the steady
    angle is reached only over the peel: on the 72 cm strip a shallow pull (steady angle under 90)
    needs less than the steady pull, and on a 10 m strip the two agree."""
    f90 = 25.0
    for d_t in (0.3, 0.5, 0.6):
        direction = np.array([[d_t, 0.0, math.sqrt(1 - d_t ** 2)]])  # in the strip's vertical plane
        steady = f90 / (2 * d_t ** 2)
        short, long = (required_pull(direction, [LEVEL], f90, length)[0] for length in (0.72, 10.0))
        assert short < long == pytest.approx(steady, rel=0.03), (d_t, short, long, steady)
    # past d_t = 0.71 the steady angle exceeds 90 degrees: the largest pull is the start's, under F90
    steep = required_pull(np.array([[0.8, 0.0, 0.6]]), [LEVEL], f90, 10.0)[0]
    assert f90 / (2 * 0.8 ** 2) < steep < f90
    away, into = required_pull(np.stack([_pull(45, 180), np.array([0.6, 0.0, -0.8])]), [LEVEL, LEVEL], f90, 0.72)
    assert away > 20 * f90 and np.isinf(into)  # a pull away from the attached part shears the front


def test_the_finite_strip_law_narrows_the_cone_on_a_cylinder():
    """In-plane pulls at elevation beta over the strip, hold 160 N. fidelity.py's cone, measured in the
    simulator: 0-75 degrees on a flat strip, 0-30 on a 0.6 m cylinder, 0-45 on 0.9 and 1.2 m."""
    cylinder = {**LEVEL, "kind": "cylinder", "radius": 0.6}
    betas = np.array([20.0, 40.0, 70.0])
    d = np.stack([np.cos(np.radians(betas)), 0 * betas, np.sin(np.radians(betas))], -1)
    flat = required_pull(d, [LEVEL] * 3, 25.3, 0.72) < 160.0
    curved = required_pull(d, [cylinder] * 3, 25.3, 0.72) < 160.0
    assert flat.tolist() == [True, True, True] and curved.tolist() == [True, False, False]
    with pytest.raises(ValueError, match="cuboid"):
        required_pull(d[:1], [{**LEVEL, "kind": "cuboid"}], 25.3, 0.72)


def _episode(direction: np.ndarray) -> str:
    from velcro_rl.baselines import OpenLoop
    from velcro_rl.envs import Geometry, load, spec

    env = load(Geometry("flat"), seed=0)
    policy = OpenLoop(direction=direction, mode="ray")
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(policy(timestep))
    return spec.Outcome(env.task.outcome).name.lower()


def test_the_committed_peel_test_gives_the_threshold_these_tests_use():
    peel = json.loads((REPO / "results" / "mechanics" / "peel_test.json").read_text())
    assert threshold(peel["kendall_F90_N"], peel["hold_N"]) == pytest.approx(0.28, abs=0.01)


@pytest.mark.parametrize("alpha, azimuth, outcome", [
    (80, 60, "success"),    # sideways, but d.t = 0.49 > 0.28: the law says it peels
    (80, 80, "lost_hold"),  # d.t = 0.17 < 0.28: a steady peel would need 430 N, over the 160 N hold
    (45, 120, "lost_hold"),  # away from the attached part
])
def test_a_straight_pull_on_the_simulator_follows_the_law(alpha, azimuth, outcome):
    assert _episode(_pull(alpha, azimuth)) == outcome
