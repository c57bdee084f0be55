"""The velcro dm_control domain: specs, determinism, physics invariants, bad input."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import dm_env
import numpy as np
import pytest
from dm_env import test_utils

from velcro_rl.baselines import GeomGreedy, OpenLoop
from velcro_rl.envs import CASE_SIZES, Geometry, load, names, spec, test_set
from velcro_rl.envs.geometry import GeometryDistribution
from velcro_rl.envs.model import ModelParams, handle_attachment_points, strip_layout
from velcro_rl.envs.pinch import Pinch
from velcro_rl.envs.strip import Strip

from strip_reference import ReferenceStrip

PULL_UP = 4  # +z


def rollout(env, actions):
    steps = [env.reset()]
    for action in actions:
        steps.append(env.step(action))
        if steps[-1].last():
            break
    return steps


def assert_conforms(env, timestep):
    for key, obs_spec in env.observation_spec().items():
        obs_spec.validate(timestep.observation[key])
        assert np.isfinite(timestep.observation[key]).all(), key
    if not timestep.first():
        env.reward_spec().validate(np.asarray(timestep.reward, env.reward_spec().dtype))
        assert timestep.reward >= 0
        assert timestep.discount in (0.0, 1.0)


# ------------------------------------------------------------------------------------ geometry
@pytest.mark.parametrize("kwargs, field", [
    (dict(kind="sphere"), "kind"),
    (dict(offset=(0.0, math.nan, 0.0)), "offset"),
    (dict(offset=(0.0, 0.0)), "offset"),
    (dict(euler=(1.2, 0.0, 0.0)), "euler"),
    (dict(kind="cylinder", radius=0.05), "radius"),
    (dict(kind="cuboid", edge=-1.0), "edge"),
])
def test_invalid_geometry_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"Geometry.{field}"):
        Geometry(**kwargs)


def test_invalid_distribution_names_the_field():
    with pytest.raises(ValueError, match="cylinder_probability"):
        GeometryDistribution(cylinder_probability=1.5)


@pytest.mark.parametrize("kwargs, word", [
    (dict(delta=-0.01), "delta"),
    (dict(num_samples=0), "num_samples"),
    (dict(max_actions=2.5), "max_actions"),
    (dict(grip_force=float("nan")), "grip_force"),
    (dict(hook_break_length=0.001), "hook_break_length"),
    (dict(action_duration=5.0), "action_duration"),
    (dict(gripforce=10.0), "gripforce"),
])
def test_invalid_parameter_names_it(kwargs, word):
    with pytest.raises(ValueError, match=word):
        load("flat", seed=0, **kwargs)


def test_unknown_environment_name():
    with pytest.raises(ValueError, match="unknown environment"):
        load("flatt")


def test_test_sets_are_fixed_and_sized():
    for case, size in CASE_SIZES.items():
        first, second = test_set(case), test_set(case)
        assert len(first) == size
        assert first == second
    case1, case2, case3 = test_set(1), test_set(2), test_set(3)
    assert all(g.kind == "flat" and g.euler[:2] == (0.0, 0.0) for g in case1)
    assert any(abs(g.euler[0]) > 0.5 for g in case2)
    cylinders = sum(g.kind == "cylinder" for g in case3) / len(case3)
    assert 0.4 < cylinders < 0.6
    # Pinned values: the first geometry of each set and a digest of every set, as measured on
    # 2026-12-15 (numpy's default_rng). A changed sampler, seed or library fails here.
    assert case1[0].offset[:2] == pytest.approx((-0.12309294776538193, 0.18874172807897024), abs=1e-12)
    assert case1[0].euler[2] == pytest.approx(-2.8742899148624224, abs=1e-12)
    assert case2[0].euler == pytest.approx((0.3770577671499768, 0.4336208698992701, -0.9312873792838916), abs=1e-12)
    assert case3[0].offset[:2] == pytest.approx((-0.15617978469326102, -0.0982070203145054), abs=1e-12)
    digests = {c: _test_set_digest(s) for c, s in ((1, case1), (2, case2), (3, case3))}
    assert digests == {1: "07f5d799685a8fa1", 2: "7c57bea4642f4282", 3: "60a20634d6008963"}


def _test_set_digest(geometries) -> str:
    """sha256 (16 hex digits) of every geometry's kind, offset, euler and radius rounded to 1e-9."""
    import hashlib
    import json

    rows = [[g.kind, [round(x, 9) for x in g.offset], [round(x, 9) for x in g.euler], round(g.radius, 9)]
            for g in geometries]
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


def test_invalid_action_raises():
    env = load("flat", seed=0, max_actions=3)
    env.reset()
    for bad in (6, -1, 2.5):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


# ------------------------------------------------------------------------------------ suite-style properties
@pytest.mark.parametrize("name", names())
def test_named_environment_properties(name):
    env = load(name, seed=3, max_actions=10)
    rng = np.random.default_rng(0)
    actions = [PULL_UP] * 6 + list(rng.integers(0, spec.NUM_ACTIONS, 4))
    first = rollout(env, actions)
    for timestep in first:
        assert_conforms(env, timestep)
    assert first[-1].last(), "max_actions must end the episode"
    # No observation is constant over the trajectory.
    for key in env.observation_spec():
        values = np.stack([t.observation[key] for t in first])
        assert np.ptp(values, axis=0).max() > 0, key
    # Same seed, same actions: identical trajectory.
    again = rollout(load(name, seed=3, max_actions=10), actions)
    for a, b in zip(first, again):
        for key in env.observation_spec():
            np.testing.assert_array_equal(a.observation[key], b.observation[key])
        assert a.reward == b.reward
    # The initial state is randomised across episodes and seeds.
    second_episode = env.reset().observation[spec.POSITION]
    other_seed = load(name, seed=4, max_actions=10).reset().observation[spec.POSITION]
    assert not np.allclose(first[0].observation[spec.POSITION], second_episode)
    assert not np.allclose(first[0].observation[spec.POSITION], other_seed)


class VelcroEnvironmentTest(test_utils.EnvironmentTestMixin):
    """dm_env's own conformance tests on the training distribution (cylinders and flats, tilted)."""

    def make_object_under_test(self):
        return load("train", seed=1, max_actions=8)

    def make_action_sequence(self):
        for _ in range(12):  # longer than max_actions: the sequence crosses an episode end
            yield np.int64(PULL_UP)


import absl.testing.absltest  # noqa: E402  (dm_env's mixin needs an absltest.TestCase)


class TestVelcroEnvironment(VelcroEnvironmentTest, absl.testing.absltest.TestCase):
    pass


# ------------------------------------------------------------------------------------ physics invariants
def test_peel_invariants_and_success():
    env = load(Geometry("flat", euler=(0.0, 0.0, 0.7)), privileged=True)
    policy = GeomGreedy()
    timestep = env.reset()
    attached = env.physics.hooks_attached()
    assert attached.all() and attached.size == 216
    total = 0.0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        now = env.physics.hooks_attached()
        assert not (now & ~attached).any(), "a hook re-attached"
        broken = int((attached & ~now).sum())
        assert timestep.reward == broken
        total += timestep.reward
        attached = now
        status = timestep.observation[spec.STATUS]
        assert bool(status[spec.STATUS_SUCCESS]) == (not now.any())
        assert status[spec.STATUS_PEELED] == pytest.approx(1 - now.mean())
    assert env.task.outcome == spec.Outcome.SUCCESS
    assert timestep.discount == 0.0 and total == 216


def test_shear_pull_loses_hold_and_terminates():
    env = load(Geometry("flat"), max_actions=60)
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(1)  # -x: straight back along the surface, a lap-shear pull
    assert env.task.outcome == spec.Outcome.LOST_HOLD
    assert timestep.discount == 0.0
    assert timestep.observation[spec.STATUS][spec.STATUS_LOST_HOLD] == 1.0
    assert not env.physics.holding()


def test_time_limit_truncates_with_discount_one():
    env = load(Geometry("flat"), max_actions=3)
    steps = rollout(env, [PULL_UP] * 4)  # three pulls cannot peel the whole strip
    assert steps[-1].last() and len(steps) == 4
    assert steps[-1].discount == 1.0
    assert env.task.outcome == spec.Outcome.TIME_LIMIT


def test_diverging_simulation_ends_with_flag_and_finite_observations():
    env = load(Geometry("flat"), max_actions=10)
    env.reset()
    env.step(PULL_UP)
    env.physics.data.qvel[:] = np.inf  # a blown-up state
    timestep = env.step(PULL_UP)
    assert timestep.last() and timestep.discount == 0.0
    assert env.task.outcome == spec.Outcome.DIVERGED
    assert timestep.observation[spec.STATUS][spec.STATUS_DIVERGED] == 1.0
    for value in timestep.observation.values():
        assert np.isfinite(value).all()
    # The environment recovers: the next episode starts cleanly.
    assert env.reset().first() and env.task.outcome == spec.Outcome.RUNNING


# ------------------------------------------------------------------------------------ baselines
def test_geom_greedy_needs_privileged_observations():
    env = load("flat", seed=0, max_actions=2)
    with pytest.raises(ValueError, match="privileged"):
        GeomGreedy()(env.reset())


def test_open_loop_follows_one_upward_ray_per_episode():
    """The paper's open loop: one upper-hemisphere direction per episode, followed as a straight
    line: the commanded staircase stays within one primitive of the ray and advances along it."""
    env = load("flat", seed=0, max_actions=12, privileged=False, hook_break_length=10.0,
               hook_shear_break_length=10.0, grip_force=1000.0)  # nothing ends the episode early
    policy = OpenLoop(seed=5)
    timestep = env.reset()
    start = timestep.observation[spec.POSITION][:3].copy()
    commanded = start.copy()
    directions = np.asarray(spec.ACTION_DIRECTIONS)
    while not timestep.last():
        action = policy(timestep)
        commanded = commanded + 0.015 * directions[action]
        timestep = env.step(action)
    u = policy.direction
    assert u[2] >= 0 and abs(np.linalg.norm(u) - 1) < 1e-12
    offset = commanded - start
    along = offset @ u
    assert along > 0.5 * 12 * 0.015 * np.abs(u).max()  # it went out along the ray
    assert np.linalg.norm(offset - along * u) < 0.015 * np.sqrt(3)  # and stayed within a step of it
    assert OpenLoop(seed=5)(env.reset()) == OpenLoop(seed=5)(env.reset())  # seeded
    fixed = OpenLoop(mode="axis", direction=(0.2, 0.1, 1.0))
    assert {fixed(env.reset()) for _ in range(3)} == {4}  # +z is best aligned, every step
    with pytest.raises(ValueError, match="mode"):
        OpenLoop(mode="diagonal")
    with pytest.raises(ValueError, match="direction"):
        OpenLoop(direction=(0, 0, 0))


def _boundary_observation(point, normal, tangent, gripper):
    return {spec.BOUNDARY_POINT: np.asarray(point, float), spec.BOUNDARY_NORMAL: np.asarray(normal, float),
            spec.BOUNDARY_DIRECTION: np.asarray(tangent, float),
            spec.POSITION: np.concatenate([np.asarray(gripper, float), np.zeros(3)])}


def test_geom_greedy_heads_for_the_ray_at_its_peel_angle():
    # Flat strip along +x, boundary at the origin, gripper 0.2 m up and 0.2 m back: flap at 45 deg.
    observation = _boundary_observation([0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [-0.2, 0, 0.2])
    policy = GeomGreedy(peel_angle=90.0, tolerance=90.0)
    assert policy.flap_angle(observation) == pytest.approx(45.0)
    target = policy.target(dm_env.restart(observation).observation)
    # On the ray at 90 degrees (straight above B), one lead beyond the flap's length.
    np.testing.assert_allclose(target, [0.0, 0.0, np.hypot(0.2, 0.2) + policy.lead], atol=1e-12)
    policy._flap_length = None
    assert policy(dm_env.restart(observation)) == 0  # +x swings the flap up toward 90 degrees
    # A flap at the wanted angle is pulled along it: straight above B, +z.
    above = _boundary_observation([0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [0.0, 0, 0.2])
    assert GeomGreedy(peel_angle=90.0)(dm_env.restart(above)) == 4


def test_geom_greedy_swings_a_low_flap_back_instead_of_lifting():
    """Far below the wanted angle, a lift would peel ever faster ahead of the gripper: the policy
    takes a move toward the attached part that is not a lift, even where +z is best aligned with
    its target (a strip running diagonally to the world axes)."""
    diagonal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    gripper = -0.3 * diagonal + np.array([0, 0, 0.1])  # flap at 18 degrees
    observation = _boundary_observation([0, 0, 0], [0, 0, 1.0], diagonal, gripper)
    assert GeomGreedy(peel_angle=80.0, tolerance=90.0)(dm_env.restart(observation)) == 4  # unguarded: +z
    assert GeomGreedy(peel_angle=80.0)(dm_env.restart(observation)) in (0, 2)  # +x or +y
    with pytest.raises(ValueError, match="peel_angle"):
        GeomGreedy(peel_angle=0.0)
    with pytest.raises(ValueError, match="lead"):
        GeomGreedy(lead=0.0)


@pytest.mark.parametrize("case, index", [(2, 16), (2, 18), (3, 3), (3, 32), (3, 33)])
def test_geom_greedy_does_not_dither_on_a_short_or_slack_flap(case, index):
    """Geometries where earlier rules went back and forth until the time limit (measured: 200
    actions, 0-25 % peeled): heading for the target alternated with swinging the flap back."""
    env = load(test_set(case)[index], privileged=True)
    policy = GeomGreedy()
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(policy(timestep))
    assert env.task.outcome == spec.Outcome.SUCCESS


def test_strip_coupling_interval_matches_every_step_solving():
    """Solving the strip every 3 or 7 MuJoCo steps (7 is the default), with the linearised handle
    coupling and its predictor, peels like solving it at every MuJoCo step (measured on the stiff
    strip: 42 hooks at every interval; median peak force 32.43 N every step, 32.42 every 3, 32.41
    every 7, but 37.97 every 14, whose peaks run up to 60 % high)."""
    results = []
    for interval in (1, 3, 7):
        env = load(Geometry("flat", euler=(0.3, -0.2, 0.5)), strip_interval=interval, max_actions=24)
        timestep = env.reset()
        broken, forces = 0.0, []
        for k in range(24):
            timestep = env.step([0, 4][k % 2])  # +x, +z alternately: a 135 degree peel
            broken += timestep.reward
            tactile = timestep.observation[spec.TACTILE]
            forces.append(np.linalg.norm(tactile[:, 0:3] + tactile[:, 6:9], axis=1).max())
        results.append((broken, np.median(forces)))
    (broken_1, force_1), *coarser = results
    assert broken_1 >= 30
    for broken, force in coarser:
        assert abs(broken_1 - broken) <= 6  # at most one column apart
        assert force == pytest.approx(force_1, rel=0.05)


def test_strip_steps_never_raise_the_step_energy():
    """Each strip step is a descent step on its (backward Euler) energy, even when the handle jerks
    a slack flap around: the line search rejects overshoots that would snap the flap taut with a
    spurious force spike. Measured: without the line search the same jerks raise it by up to 1.1 J."""
    params = ModelParams()
    geometry = Geometry("flat")
    anchors, normals, surface = strip_layout(geometry, params)
    handle = handle_attachment_points(geometry, params)
    strip = Strip(anchors, normals, surface, handle, params.strip_params())
    strip.attached[: 10 * params.rows] = False  # a 20 cm peeled flap
    rng = np.random.default_rng(0)
    for _ in range(100):
        handle = handle + rng.normal(size=3) * 0.03 + np.array([0.0, 0.0, 0.003])
        start = strip.positions.copy()
        before = strip.step_energy(start, start, handle, 0.033)
        strip.solve_once(handle, handle.mean(0), 0.033)
        assert strip.step_energy(strip.positions, start, handle, 0.033) <= before + 1e-9
        assert np.abs(strip.positions - start).max() <= 0.02 + 1e-9  # the trust region
        strip.break_hooks()


@pytest.mark.parametrize("fold", [False, True], ids=["membrane", "fold_opening"])
@pytest.mark.parametrize("geometry", [Geometry("flat"), Geometry("cylinder", radius=0.6),
                                      Geometry("flat", euler=(0.3, -0.2, 0.5))])
def test_compiled_strip_step_matches_the_numpy_reference(geometry, fold):
    """The numba kernels compute the same linearised solve as the vectorised numpy/LAPACK reference:
    node positions, the handle's coupling wrench and stiffness, the linear response used by predict,
    and the hooks' damage. Jerky handle moves make the active set, the trust region and the line
    search all take part. (Compared solve by solve from the same state: over several solves a
    handle link at exactly its rest length may fall slack in one and taut in the other by rounding.)"""
    params = ModelParams(hook_fold_opening=fold)
    anchors, normals, surface = strip_layout(geometry, params)
    handle = handle_attachment_points(geometry, params)
    strips = [cls(anchors, normals, surface, handle, params.strip_params()) for cls in (Strip, ReferenceStrip)]
    rng = np.random.default_rng(1)
    compiled, reference = strips
    # The handle drifts up (or, with fold_opening, back over the attached part, so fronts fold).
    drift = (0.006 * compiled._along[0] + 0.002 * normals[0, 0] if fold
             else np.array([0.0, 0.0, 0.004]) + 0.002 * normals[0, 0])
    folded_steps = 0
    for k in range(60):
        scale = 0.03 if k % 3 == 0 else 0.002
        handle = handle + rng.normal(size=3) * scale + drift
        compiled._update_fold(handle)
        folded_steps += bool(compiled.fold.any())
        for _ in range(3):  # the first linearised solves of a strip step, each from the same state
            reference.positions, reference.attached = compiled.positions.copy(), compiled.attached.copy()
            reference.damage, reference.fold = compiled.damage.copy(), compiled.fold.copy()
            for strip in strips:
                strip.solve_once(handle, handle.mean(0), 0.0049)
            np.testing.assert_allclose(compiled.positions, reference.positions, rtol=0, atol=1e-9)
            np.testing.assert_allclose(compiled.handle_wrench, reference.handle_wrench, rtol=1e-7, atol=1e-7)
            np.testing.assert_allclose(compiled.handle_stiffness, reference.handle_stiffness, rtol=1e-7, atol=1e-5)
            np.testing.assert_allclose(compiled._handle_response, reference._handle_response, rtol=0, atol=1e-9)
        start = compiled.positions + rng.normal(size=compiled.positions.shape) * 1e-3
        energies = [Strip.step_energy(compiled, compiled.positions, start, handle, 0.0049),
                    reference.step_energy(compiled.positions, start, handle, 0.0049)]  # numba vs numpy
        assert energies[0] == pytest.approx(energies[1], rel=1e-10, abs=1e-10)
        broken = [strip.break_hooks() for strip in strips]
        np.testing.assert_allclose(compiled.damage, reference.damage, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(*broken)
    assert not compiled.attached[: 3 * params.rows].any()  # the pulls did peel
    assert (folded_steps > 0) if fold else (folded_steps == 0)  # the fold law took part where it is on


class _SolveOnceLoopStrip(Strip):
    """A strip stepped by the Python loop of :meth:`Strip.solve_once` calls that ``Strip.step`` was
    before its loop was compiled: the reference for the compiled Newton loop."""

    def step(self, handle_points, handle_centre, dt):
        handle_points = np.ascontiguousarray(handle_points, float)
        handle_centre = np.ascontiguousarray(handle_centre, float)
        self._update_fold(handle_points)
        previous = None
        for iteration in range(1, self.params.newton_iterations + 1):
            if not self.solve_once(handle_points, handle_centre, dt):
                break
            force = self.handle_wrench[:3]
            if previous is not None and np.abs(force - previous).max() <= self.params.wrench_tolerance:
                break
            previous = force.copy()
        self.last_iterations = iteration


@pytest.mark.parametrize("fold", [False, True], ids=["membrane", "fold_opening"])
def test_compiled_newton_loop_is_the_solve_once_loop(fold):
    """``Strip.step`` (one compiled call) gives bit for bit what the loop of ``solve_once`` calls
    gives: positions, the handle's wrench, stiffness and linear response, the solves and passes it
    took, through peels whose steps take from 2 up to the cap of linearised solves. (Both confirm a
    settled step with a full solve; the chord rule is compared with this one below.)"""
    params = ModelParams(hook_fold_opening=fold, strip_chord_confirm=False)
    geometry = Geometry("cylinder", radius=0.6)
    anchors, normals, surface = strip_layout(geometry, params)
    handle = handle_attachment_points(geometry, params)
    compiled, reference = (cls(anchors, normals, surface, handle, params.strip_params())
                           for cls in (Strip, _SolveOnceLoopStrip))
    rng = np.random.default_rng(3)
    drift = (0.006 * compiled._along[0] + 0.002 * normals[0, 0] if fold
             else np.array([0.0, 0.0, 0.004]) + 0.002 * normals[0, 0])
    solves = set()
    for k in range(80):
        handle = handle + rng.normal(size=3) * (0.03 if k % 3 == 0 else 0.002) + drift
        for strip in (compiled, reference):
            strip.step(handle, handle.mean(0), 0.0049)
        assert compiled.last_iterations == reference.last_iterations
        assert compiled.last_passes == reference.last_passes
        solves.add(compiled.last_iterations)
        np.testing.assert_array_equal(compiled.positions, reference.positions)
        np.testing.assert_array_equal(compiled.handle_wrench, reference.handle_wrench)
        np.testing.assert_array_equal(compiled.handle_stiffness, reference.handle_stiffness)
        np.testing.assert_array_equal(compiled._handle_response, reference._handle_response)
        motion = np.concatenate([rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2])
        for strip in (compiled, reference):
            strip.predict(motion)
            strip.break_hooks()
    assert not compiled.attached[: 3 * params.rows].any()  # the pulls did peel
    assert {n % 2 for n in solves} == {0, 1}  # steps ended in each of the loop's two position buffers
    assert max(solves) >= 4


def test_chord_confirmation_matches_the_full_rule_on_a_real_peel():
    """The chord rule (``StripParams.chord_confirm``) ends a settled strip step one
    full solve early, and gives what the full rule gives from the same states to the tolerance of
    the rule itself. From every third strip state of a real GeomGreedy peel (case 2, the full rule),
    both rules step once. Measured on three peels (cases 2 and 3, 1,221 states): a chord step
    confirms 93 % of steps, full solves per step fall from 2.4 to 1.3, and the handle's force differs
    by 0.0001 N at the median, 0.12 N at the 99th percentile (the rule's tolerance is 0.05 N per
    solve), at most 0.54 N; node positions by 0.7 mm at the 99th percentile. The same geometry
    peeled with the chord rule ends as with the full rule."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from strip_step_parts import record_peel  # the recorder of a peel's strip states

    from velcro_rl.envs import strip_kernels

    full_env, states, full_peeled = record_peel(2, 0)
    chord_env, _, chord_peeled = record_peel(2, 0, chord=True)
    assert (chord_env.task.outcome, chord_peeled) == (full_env.task.outcome, full_peeled)
    assert full_env.task.outcome == spec.Outcome.SUCCESS

    strip = full_env.physics.strip
    params = strip.params
    force_gaps, position_gaps, chorded, solves = [], [], [], {False: [], True: []}
    for inputs in states[::3]:
        results = {}
        for chord in (False, True):
            positions, wrench = np.empty_like(strip.positions), np.empty(6)
            _, full_solves, chord_ended = strip_kernels.strip_newton(
                *inputs, params.newton_iterations, params.wrench_tolerance, chord, positions,
                np.zeros((strip._n, 6)), np.empty((6, 6)), wrench, np.zeros_like(strip._band),
                np.empty_like(positions))
            results[chord] = positions, wrench
            solves[chord].append(full_solves)
        chorded.append(chord_ended)
        force_gaps.append(np.abs(results[True][1][:3] - results[False][1][:3]).max())
        position_gaps.append(np.abs(results[True][0] - results[False][0]).max())
    assert len(states) > 900  # a whole peel
    assert np.mean(chorded) >= 0.8
    assert np.mean(solves[False]) - np.mean(solves[True]) >= 0.8
    assert np.median(force_gaps) <= 0.01
    assert np.percentile(force_gaps, 99) <= 3 * params.wrench_tolerance
    assert max(force_gaps) <= 1.0
    assert np.percentile(position_gaps, 99) <= 1e-3


def test_strip_params_need_at_least_one_solve_per_step():
    """A strip step with no linearised solve would leave the strip unsolved (and the compiled loop
    would report it as a divergence): the parameter is refused up front, by name."""
    from velcro_rl.envs.strip import StripParams

    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="newton_iterations"):
            StripParams(newton_iterations=bad)
    assert StripParams(newton_iterations=1).newton_iterations == 1


def _net_force(timestep) -> float:
    tactile = timestep.observation[spec.TACTILE]
    return float(np.linalg.norm(tactile[:, 0:3] + tactile[:, 6:9], axis=1).max())


def test_fingertip_wrenches_are_the_load_the_strip_puts_on_the_held_tab():
    """The pinch (a weld) carries what the strip pulls on the handle plus the handle's weight: its
    force and its torque about the pinch centre. Each pad reads half of it plus the squeeze, which
    pushes the pads apart and cancels in the sum."""
    env = load(Geometry("flat", euler=(0.0, 0.0, 0.7)))
    env.reset()
    env.step(PULL_UP)  # the strip now pulls the handle down and back
    physics = env.physics
    physics.begin_move(np.zeros(3), 105)  # hold still: quasi-static
    physics.step(105)
    wrenches = physics.fingertip_wrenches()
    data, model = physics._raw_data, physics._raw_model
    handle = physics._handle_body
    weight = model.body_mass[handle] * model.opt.gravity
    strip_force, strip_torque = data.xfrc_applied[handle, :3], data.xfrc_applied[handle, 3:]  # at the COM
    assert np.linalg.norm(strip_force) > 5.0  # a real load
    np.testing.assert_allclose(wrenches[0, :3] + wrenches[1, :3], strip_force + weight, rtol=0, atol=0.05)
    pinch = data.site_xpos[physics._grasp_site]
    expected_torque = strip_torque + np.cross(data.xipos[handle] - pinch, strip_force + weight)
    np.testing.assert_allclose(wrenches[0, 3:] + wrenches[1, 3:], expected_torque, rtol=0, atol=2e-3)
    palm_y = data.xmat[physics._palm_body].reshape(3, 3)[:, 1]
    np.testing.assert_allclose((wrenches[0, :3] - wrenches[1, :3]) / 2, physics.params.grip_force * palm_y,
                               atol=1e-9)
    assert 0.0 < physics.pinch_load() < 1.0 and physics.holding()


def test_pinch_slips_twists_and_tips_at_its_friction_limits():
    pinch = Pinch(squeeze=65.0, friction=1.2, half_size=(0.02, 0.02))
    assert pinch.slip_force == pytest.approx(156.0)
    assert pinch.load([155.0, 0, 0], np.zeros(3)) < 1.0 < pinch.load([157.0, 0, 0], np.zeros(3))
    assert pinch.load([0, 0, 157.0], np.zeros(3)) > 1.0  # any direction along the pads
    assert pinch.load([0, 1000.0, 0], np.zeros(3)) == 0.0  # along the closing axis: the linkage carries it
    # Torsion about the closing axis: a uniformly pressed square patch's mean radius is 0.7652 a.
    assert pinch.slip_torque == pytest.approx(156.0 * 0.02 * 0.7652, rel=1e-3)
    assert pinch.load([78.0, 0, 0], [0, 0.866 * pinch.slip_torque, 0]) == pytest.approx(1.0, abs=1e-3)  # ellipse
    # Tipping about an axis in the pad plane: both pads' pressure at one edge, 2 N a.
    tip = 2 * 65.0 * 0.02
    assert pinch.load(np.zeros(3), [0.99 * tip, 0, 0]) < 1.0 < pinch.load(np.zeros(3), [1.01 * tip, 0, 0])
    assert pinch.load(np.zeros(3), [0, 0, 1.01 * tip]) > 1.0
    fingers = pinch.finger_wrenches(np.array([3.0, -2.0, 40.0]), np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(fingers.sum(0), [3.0, -2.0, 40.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(fingers[0, :3] - fingers[1, :3], [0, 130.0, 0])
    with pytest.raises(ValueError, match="squeeze"):
        Pinch(squeeze=0.0, friction=1.2, half_size=(0.02, 0.02))


@pytest.mark.parametrize("times_the_limit, diverged", [(1.5, False), (3.5, True)])
def test_a_pinch_load_far_past_its_limit_is_flagged_as_divergence(monkeypatch, times_the_limit, diverged):
    """Just past the limit the pinch lets go (a lost hold); several times past it at one check is a
    failed solve, and the episode ends flagged as diverged."""
    env = load(Geometry())
    env.reset()
    physics = env.physics
    load_force = np.array([0.0, 0.0, times_the_limit * physics.pinch.slip_force])
    monkeypatch.setattr(physics, "pinch_wrench", lambda: (load_force, np.zeros(3)))
    timestep = env.step(PULL_UP)
    assert timestep.last() and not physics.holding()
    expected = spec.Outcome.DIVERGED if diverged else spec.Outcome.LOST_HOLD
    assert env.task.outcome == expected and timestep.discount == 0.0


def test_the_hold_is_lost_when_the_pull_exceeds_what_the_pinch_carries():
    """On hooks that never break, a straight lift pulls until friction gives way: 2 x 1.2 x 65 N."""
    env = load(Geometry(), hook_break_length=10.0, hook_shear_break_length=10.0)
    timestep, peak = env.reset(), 0.0
    while not timestep.last():
        timestep = env.step(PULL_UP)
        peak = max(peak, _net_force(timestep))
    assert env.task.outcome == spec.Outcome.LOST_HOLD
    assert peak == pytest.approx(2 * 1.2 * 65.0, rel=0.05)


def test_a_straight_lift_cannot_peel_a_flat_strip():
    """An inextensible strip lifted by its end can peel only as far as its end's slack allows; then
    the pull rises until the pinch lets go (docs/simulator.md)."""
    env = load(Geometry())
    timestep, peak = env.reset(), 0.0
    while not timestep.last():
        timestep = env.step(PULL_UP)
        peak = max(peak, _net_force(timestep))
    assert env.task.outcome == spec.Outcome.LOST_HOLD
    assert timestep.observation[spec.STATUS][spec.STATUS_PEELED] < 0.9
    assert peak > 0.9 * 2 * 1.2 * 65.0


def test_a_constant_angle_peel_inside_the_cone_peels_the_whole_strip():
    """Held at 90 degrees (the flap straight off the surface at the front) the strip peels at about
    F90, far below what the pinch carries."""
    env = load(Geometry(), privileged=True)
    policy = GeomGreedy(peel_angle=90.0)
    timestep, peak = env.reset(), 0.0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        peak = max(peak, _net_force(timestep))
    assert env.task.outcome == spec.Outcome.SUCCESS
    assert peak < 0.6 * 2 * 1.2 * 65.0


def test_compiled_handle_motion_matches_mujocos_quaternion_functions():
    import mujoco

    from velcro_rl.envs import mujoco_kernels

    rng = np.random.default_rng(0)
    for _ in range(20):
        origin_quat = rng.normal(size=4)
        origin_quat /= np.linalg.norm(origin_quat)
        qpos = np.concatenate([rng.normal(size=7), rng.normal(size=3)])
        qpos[3:7] /= np.linalg.norm(qpos[3:7])
        origin = rng.normal(size=3)
        motion = np.empty(6)
        mujoco_kernels.handle_motion(qpos, 0, origin, origin_quat, motion)
        body, world = np.empty(3), np.empty(3)
        mujoco.mju_subQuat(body, qpos[3:7], origin_quat)
        mujoco.mju_rotVecQuat(world, body, origin_quat)
        np.testing.assert_allclose(motion, np.concatenate([qpos[:3] - origin, world]), rtol=0, atol=1e-12)
    # Raw pointers go to MuJoCo: another dtype or layout is refused, not misread.
    with pytest.raises(TypeError):
        mujoco_kernels.handle_motion(qpos, 0, origin, origin_quat.astype(np.float32), motion)
    with pytest.raises(TypeError):
        mujoco_kernels.handle_motion(qpos, 0, origin, np.stack([origin_quat, origin_quat], 1)[:, 0], motion)


def test_stiffer_hooks_in_shear_hold_the_strip_closer_to_its_anchors():
    """``hook_shear_stiffness`` stiffens the hooks in the surface plane only (their energy is
    k_shear/2 |d|^2 in plane and k_hook/2 d^2 along the normal), so a pull along the surface moves the
    attached nodes less in the plane than with isotropic hooks. Every step stays a descent step of its energy."""
    params = ModelParams()
    geometry = Geometry("flat", euler=(0.3, 0.0, 0.4))
    anchors, normals, surface = strip_layout(geometry, params)
    handle = handle_attachment_points(geometry, params)

    def make(shear_stiffness):
        return Strip(anchors, normals, surface, handle,
                     dataclasses.replace(params, hook_shear_stiffness=shear_stiffness).strip_params())

    # One node moved off its anchor: against isotropic hooks, the stiffer-in-shear ones add
    # (k_shear - k_hook)/2 |d|^2 in the plane and nothing along the normal.
    stiff, isotropic = make(2000.0), make(None)
    node = 20 * params.rows
    normal = stiff.normals[node]
    in_plane = np.cross(normal, [0.0, 1.0, 0.0])
    in_plane /= np.linalg.norm(in_plane)
    for direction, extra in ((normal, 0.0), (in_plane, 0.5 * (2000.0 - params.hook_stiffness) * 0.003 ** 2)):
        moved = stiff.anchors.copy()
        moved[node] += 0.003 * direction
        energies = [strip.step_energy(moved, moved, handle, 1.0) for strip in (stiff, isotropic)]
        assert energies[0] - energies[1] == pytest.approx(extra, abs=1e-12)

    def displacement(shear_stiffness, pull):
        strip = make(shear_stiffness)
        points = handle + pull
        for _ in range(30):
            start = strip.positions.copy()
            before = strip.step_energy(start, start, points, 0.033)
            strip.step(points, points.mean(0), 0.033)
            assert strip.step_energy(strip.positions, start, points, 0.033) <= before + 1e-9
        moved = (strip.positions - strip.anchors)[params.rows:]  # beyond the first column
        in_plane = moved - np.einsum("ij,ij->i", moved, strip.normals[params.rows:])[:, None] * strip.normals[params.rows:]
        return np.linalg.norm(in_plane, axis=1).max()

    # A chain of links on an elastic foundation: its end moves as 1 / sqrt(k_hook) (1 / sqrt(5) here;
    # measured 0.51 on this discrete strip).
    along = -0.004 * np.array(geometry.surface_frame(np.zeros(1), np.zeros(1))[1][0])
    assert displacement(2000.0, along) < 0.6 * displacement(None, along)


def test_invalid_hook_shear_stiffness_names_it():
    with pytest.raises(ValueError, match="hook_shear_stiffness"):
        load("flat", hook_shear_stiffness=-1.0)
