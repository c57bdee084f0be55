"""The grasp-aligned frame (``TaskParams.grasp_frame``): a relabelling of the world, on the real simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from velcro_rl.envs import Geometry, frames, load, spec


def test_quarter_turns_relabel_the_primitives():
    # one turn: the frame's +x is the world's +y, its +y the world's -x
    assert [frames.world_action(a, 1) for a in range(6)] == [2, 3, 1, 0, 4, 5]
    for turns in range(4):
        assert sorted(frames.world_action(a, turns) for a in range(6)) == list(range(6))
        assert np.allclose(frames.turn_matrix(turns) @ frames.turn_matrix(-turns), np.eye(3))


@pytest.mark.parametrize("heading, turns", [(0.0, 0), (0.7, 0), (0.9, 1), (math.pi, 2), (-math.pi, 2),
                                            (-1.0, 3), (-0.7, 0)])
def test_heading_turns_bring_the_heading_within_45_degrees_of_x(heading, turns):
    assert frames.heading_turns(heading) == turns
    local = frames.to_frame(np.array([math.cos(heading), math.sin(heading), 0.0]), turns)
    assert local[0] >= math.cos(math.pi / 4) - 1e-9


def test_heading_turns_refuse_a_non_finite_heading():
    with pytest.raises(ValueError, match="finite"):
        frames.heading_turns(float("nan"))


def test_grasp_frame_with_a_camera_is_refused():
    with pytest.raises(ValueError, match="grasp_frame"):
        load("case2", seed=0, grasp_frame=True, camera_size=32)


@pytest.mark.parametrize("yaw", [0.3, 1.2, 2.6, -2.0])
def test_the_grasp_frame_is_the_world_turned_and_relabelled(yaw):
    """The same geometry and the frame's actions mapped to the world's give the same physics; the
    observations are the world's turned by the episode's quarter turns."""
    geometry = Geometry(kind="flat", offset=(0.05, -0.1, 0.0), euler=(0.2, 0.3, yaw))
    world = load(geometry, seed=0, privileged=True)
    local = load(geometry, seed=0, privileged=True, grasp_frame=True)
    world.reset()
    local.reset()
    turns = local.task.frame_turns
    assert turns == frames.heading_turns(yaw)
    rng = np.random.default_rng(1)
    for step in range(4):
        action = 4 if step == 0 else int(rng.integers(6))
        a = local.step(action)
        b = world.step(frames.world_action(action, turns))
        assert a.reward == b.reward
        np.testing.assert_allclose(a.observation[spec.TACTILE],
                                   frames.tactile_to_frame(b.observation[spec.TACTILE], turns), atol=1e-9)
        np.testing.assert_allclose(a.observation[spec.POSITION],
                                   frames.pose_to_frame(b.observation[spec.POSITION], turns), atol=1e-12)
        for key in spec.PRIVILEGED_KEYS:
            np.testing.assert_allclose(a.observation[key], frames.to_frame(b.observation[key], turns), atol=1e-12)
        if a.last():
            break
    # the strip runs within 45 degrees of the frame's +x
    direction = local.task.get_observation(local.physics)[spec.BOUNDARY_DIRECTION]
    heading = direction[:2] / np.linalg.norm(direction[:2])
    assert heading[0] >= math.cos(math.pi / 4) - 0.05


def test_the_world_frame_is_the_default():
    env = load("case2", seed=3)
    env.reset()
    assert env.task.frame_turns == 0 and not env.task.params.grasp_frame


def test_the_world_frame_position_does_not_carry_the_heading():
    """``position`` holds the hinges' deviation from the grasp, 0 at reset for every strip heading: a
    world-frame policy without touch cannot know which way the strip runs (spec.POSITION)."""
    headings, orientations = [], []
    for yaw in (-2.5, -0.9, 0.6, 2.2):
        env = load(Geometry("flat", euler=(0.2, -0.3, yaw)))
        timestep = env.reset()
        headings.append(env.physics.palm_heading())
        orientations.append(timestep.observation[spec.POSITION][3:])
    assert np.ptp(headings) > 3.0  # the palm's yaw follows the strip
    np.testing.assert_allclose(orientations, 0.0, atol=1e-6)
