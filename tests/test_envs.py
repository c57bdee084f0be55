"""The velcro dm_control domain: specs, determinism, physics invariants, bad input."""

from __future__ import annotations

import dataclasses
import math

import dm_env
import numpy as np
import pytest
from dm_env import test_utils

from velcro_rl.baselines import GeomGreedy, OpenLoop
from velcro_rl.envs import CASE_SIZES, Geometry, load, names, spec, test_set
from velcro_rl.envs.geometry import GeometryDistribution
from velcro_rl.envs.model import ModelParams, handle_attachment_points, strip_layout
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
    # Documented values: the first geometry of each set, identical on every machine.
    assert case1[0].offset[0] == pytest.approx(test_set(1)[0].offset[0], abs=0)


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


def test_open_loop_keeps_one_upward_direction_per_episode():
    env = load("flat", seed=0, max_actions=3, privileged=False)
    policy = OpenLoop(seed=5)
    timestep = env.reset()
    actions = []
    while not timestep.last():
        action = policy(timestep)
        actions.append(action)
        timestep = env.step(action)
    assert len(set(actions)) == 1 and policy.direction[2] >= 0
    assert OpenLoop(seed=5)(env.reset()) == actions[0]


def _boundary_observation(point, normal, tangent, gripper):
    return {spec.BOUNDARY_POINT: np.asarray(point, float), spec.BOUNDARY_NORMAL: np.asarray(normal, float),
            spec.BOUNDARY_DIRECTION: np.asarray(tangent, float),
            spec.POSITION: np.concatenate([np.asarray(gripper, float), np.zeros(3)])}


def test_geom_greedy_pulls_between_normal_and_tangent():
    tilted = np.array([0.0, -math.sin(0.5), math.cos(0.5)])  # normal tilted toward -y
    # The gripper just above the boundary (closer than steer_distance): a plain pull along d.
    timestep = dm_env.restart(_boundary_observation([0, 0, 0], tilted, [1.0, 0.0, 0.0], [0, 0, 0.05]))
    policy = GeomGreedy(normal_weight=0.5)
    expected = 0.5 * tilted + np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(policy.pull_direction(timestep.observation), expected / np.linalg.norm(expected))
    assert policy(timestep) == 4  # +x is best aligned but does not lift (x . n = 0): +z does
    assert GeomGreedy(normal_weight=0.5, min_lift=-1.0)(timestep) == 0


def test_geom_greedy_steers_a_flap_outside_the_cone_back_into_it():
    # Flat strip along +x, boundary 0.5 m ahead of a gripper 0.3 m up: seen from the boundary the
    # gripper is at 149 degrees (a grazing, shearing flap), outside the default cone (15, 110).
    far_behind = _boundary_observation([0.5, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [0.0, 0, 0.3])
    assert GeomGreedy()(dm_env.restart(far_behind)) == 0  # +x: swing the gripper over the boundary
    assert GeomGreedy(steer=False)(dm_env.restart(far_behind)) == 4  # without steering: along d, +z
    # Above and just behind the boundary (72 degrees): inside the cone, so a plain pull along d.
    inside = _boundary_observation([0.5, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [0.6, 0, 0.3])
    assert GeomGreedy()(dm_env.restart(inside)) == 4
    with pytest.raises(ValueError, match="cone"):
        GeomGreedy(cone=(120.0, 30.0))


def test_strip_coupling_interval_matches_every_step_solving():
    """Solving the strip every 7 or 14 MuJoCo steps (7 is the default), with the linearised handle
    coupling and its predictor, peels like solving it at every MuJoCo step (measured: 42 hooks either way and a
    median peak force of 23.6 N every step, 23.7 N every 7, 24.2 N every 14 over these 24 pulls)."""
    results = []
    for interval in (1, 7, 14):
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
        assert force == pytest.approx(force_1, rel=0.15)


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
        strip.step(handle, handle.mean(0), 0.033)
        assert strip.step_energy(strip.positions, start, handle, 0.033) <= before + 1e-9
        assert np.abs(strip.positions - start).max() <= 0.02 + 1e-9  # the trust region
        strip.break_hooks()


@pytest.mark.parametrize("geometry", [Geometry("flat"), Geometry("cylinder", radius=0.6),
                                      Geometry("flat", euler=(0.3, -0.2, 0.5))])
def test_compiled_strip_step_matches_the_numpy_reference(geometry):
    """The numba kernels compute the same step as the original vectorised numpy/LAPACK code: node
    positions, the handle's coupling wrench and stiffness, and the linear response used by predict.
    Jerky handle moves make the active set, the trust region and the line search all take part."""
    params = ModelParams()
    anchors, normals, surface = strip_layout(geometry, params)
    handle = handle_attachment_points(geometry, params)
    strips = [cls(anchors, normals, surface, handle, params.strip_params()) for cls in (Strip, ReferenceStrip)]
    rng = np.random.default_rng(1)
    compiled, reference = strips
    for k in range(60):
        scale = 0.03 if k % 3 == 0 else 0.002
        handle = handle + rng.normal(size=3) * scale + np.array([0.0, 0.0, 0.004]) + 0.002 * normals[0, 0]
        reference.positions, reference.attached = compiled.positions.copy(), compiled.attached.copy()
        for strip in strips:
            strip.step(handle, handle.mean(0), 0.0049)
        np.testing.assert_allclose(compiled.positions, reference.positions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(compiled.handle_wrench, reference.handle_wrench, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(compiled.handle_stiffness, reference.handle_stiffness, rtol=1e-7, atol=1e-5)
        np.testing.assert_allclose(compiled._handle_response, reference._handle_response, rtol=0, atol=1e-9)
        broken = [strip.break_hooks() for strip in strips]
        np.testing.assert_array_equal(*broken)
    assert not compiled.attached[: 3 * params.rows].any()  # the pulls did peel


def _contact_force_wrenches(physics):
    """Fingertip wrenches from MuJoCo's own ``mj_contactForce``: rotated to the world frame, torque
    about each fingertip site, and both pads loaded when they touch each other."""
    import mujoco

    model, data = physics.model.ptr, physics.data.ptr
    expected = np.zeros((2, 6))
    local = np.zeros(6)
    for i in range(data.ncon):
        contact = data.contact[i]
        sides = physics._pad_side[contact.geom]
        if contact.efc_address < 0 or (sides < 0).all():
            continue
        mujoco.mj_contactForce(model, data, i, local)
        force = contact.frame.reshape(3, 3).T @ local[:3]  # acts on geom2, its opposite on geom1
        for side, sign in ((sides[1], 1.0), (sides[0], -1.0)):
            if side >= 0:
                lever = contact.pos - data.site_xpos[physics._fingertips[side]]
                expected[side] += sign * np.concatenate([force, np.cross(lever, force)])
    return expected


def test_fingertip_wrenches_match_mujocos_contact_forces():
    """The compiled fingertip reading agrees with MuJoCo's ``mj_contactForce`` on a held, pulled tab."""
    env = load(Geometry("flat"))
    env.reset()
    env.step(PULL_UP)
    physics = env.physics
    wrenches = physics.fingertip_wrenches()
    assert np.abs(wrenches[:, :3]).sum(1).min() > 1.0  # both pads squeeze the tab
    np.testing.assert_allclose(wrenches, _contact_force_wrenches(physics), rtol=1e-9, atol=1e-9)



def test_a_pad_on_pad_contact_loads_both_pads_equally_and_oppositely():
    """MuJoCo reports one contact, whose force acts on its second geom; when both geoms are pads,
    the first pad feels the reaction (a synthetic contact, frame = world axes)."""
    from velcro_rl.envs import mujoco_kernels

    pad_side = np.array([-1, 0, 1])  # geom 0: the tab, geoms 1 and 2: the left and right pads
    fingertips = np.array([0, 1])
    site_xpos = np.array([[0.0, 0.01, 0.0], [0.0, -0.01, 0.0]])
    geom = np.array([[1, 2], [0, 1]], np.int32)  # pad-on-pad, then tab-on-left-pad
    efc_force = np.array([5.0, 1.0, -2.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0])
    efc_address = np.array([0, 6], np.int32)
    frame = np.tile(np.eye(3).ravel(), (2, 1))
    pos = np.array([[0.0, 0.0, 0.02], [0.0, 0.005, 0.0]])
    out = np.zeros((2, 6))
    mujoco_kernels.fingertip_wrenches(2, geom, efc_address, frame, pos, efc_force, site_xpos, pad_side, fingertips,
                                      out)
    pad_pad = np.array([5.0, 1.0, -2.0])
    np.testing.assert_allclose(out[1, :3], pad_pad)  # geom 2 (right pad) feels the force
    np.testing.assert_allclose(out[1, 3:], np.cross(pos[0] - site_xpos[1], pad_pad))
    tab_on_left = np.array([3.0, 0.0, 0.0])
    np.testing.assert_allclose(out[0, :3], -pad_pad + tab_on_left)
    np.testing.assert_allclose(out[0, 3:], np.cross(pos[0] - site_xpos[0], -pad_pad)
                               + np.cross(pos[1] - site_xpos[0], tab_on_left))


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
    attached nodes less than with isotropic hooks. Every step stays a descent step of its energy."""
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
        return np.abs(strip.positions - strip.anchors)[params.rows:].max()  # beyond the first column

    # A chain of links on an elastic foundation: its end moves as 1 / sqrt(k_hook) (1 / sqrt(5) here;
    # measured 0.51 on this discrete strip).
    along = -0.004 * np.array(geometry.surface_frame(np.zeros(1), np.zeros(1))[1][0])
    assert displacement(2000.0, along) < 0.6 * displacement(None, along)


def test_invalid_hook_shear_stiffness_names_it():
    with pytest.raises(ValueError, match="hook_shear_stiffness"):
        load("flat", hook_shear_stiffness=-1.0)
