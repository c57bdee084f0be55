"""The peel law of ``benchmarks/open_loop_law.py`` and the simulator's blind straight pulls.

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
sys.path.insert(0, str(REPO / "benchmarks"))

from open_loop_law import law_verdicts, strip_frames, threshold, uniform_hemisphere  # noqa: E402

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
    tangent, normal = strip_frames(LEVEL, 0.72)
    c = 0.28
    lateral_in = _pull(80, 60)    # 60 degrees to the side, d.t = 0.49
    lateral_out = _pull(80, 80)   # 80 degrees to the side, d.t = 0.17
    away = _pull(45, 180)         # back over the handle
    lift = _pull(0, 0)
    verdicts = law_verdicts(np.stack([lateral_in, lateral_out, away, lift]), tangent, normal, c)
    assert verdicts["handle"].tolist() == [True, False, False, False]
    assert verdicts["strip"].tolist() == verdicts["handle"].tolist()  # a level strip's tangent never turns


def test_uniform_pulls_peel_a_level_strip_at_one_minus_c_over_two():
    """Archimedes: d.t of a uniform direction on the upper hemisphere is uniform on [-1, 1]."""
    tangent, normal = strip_frames(LEVEL, 0.72)
    d = uniform_hemisphere(200_000, np.random.default_rng(1))
    for c in (0.2, 0.28, 0.45):
        rate = law_verdicts(d, tangent, normal, c)["handle"].mean()
        assert rate == pytest.approx((1 - c) / 2, abs=0.005)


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
