"""Names and shapes shared by the simulator, the TorchRL wrapper and the agents.

The dm_control task (``velcro_rl.envs.task``) produces exactly these observations; everything
downstream imports the constants from here instead of repeating literal strings.
"""

from __future__ import annotations

import enum

NUM_ACTIONS = 6
"""Discrete primitives: +x, -x, +y, -y, +z, -z (world frame), each a move of ``delta`` metres."""

ACTION_DIRECTIONS = (
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.0, 0.0, -1.0),
)
"""Unit world-frame direction of each action index."""

TACTILE = "tactile"
"""[n_samples, 12] per action: finger 1 force xyz, torque xyz, then finger 2 force xyz, torque xyz
(N and N m, world frame), sampled evenly over the action (default 15 samples = 30 Hz over 0.5 s)."""
TACTILE_CHANNELS = 12
FORCE_CHANNELS = (0, 1, 2, 6, 7, 8)
"""Tactile columns that hold forces (the others are torques)."""

POSITION = "position"
"""[6]: gripper position xyz (m, world frame) and its orientation's deviation from the grasp: the angles
of its three hinges (x, then y, then z; rad). The grasp sets the palm's yaw to the strip's heading
and the hinges start at 0, so the deviation is 0 at reset whatever the heading: a world-frame policy
does not observe its wrist's yaw (the authors' code observed the pads' rotation matrices;
``grasp_frame=True`` gives the heading's quadrant instead, ``velcro_rl.envs.frames``)."""

STATUS = "status"
"""[4] diagnostics, never a policy input: success, lost_hold, diverged flags (0/1) and the peeled
fraction in [0, 1]. The flags are 1 only on the final step of an episode that ended that way."""
STATUS_SUCCESS, STATUS_LOST_HOLD, STATUS_DIVERGED, STATUS_PEELED = range(4)

# Privileged observations, present only with ``privileged=True`` (geom-greedy baseline, analysis).
BOUNDARY_POINT = "boundary_point"
"""[3] centre of the peeling boundary (first still-attached column), world frame."""
BOUNDARY_NORMAL = "boundary_normal"
"""[3] unit outward surface normal at the boundary."""
BOUNDARY_DIRECTION = "boundary_direction"
"""[3] unit surface tangent at the boundary pointing toward the part still attached."""
PRIVILEGED_KEYS = (BOUNDARY_POINT, BOUNDARY_NORMAL, BOUNDARY_DIRECTION)

BOUNDARY_ESTIMATE = "boundary_estimate"
"""[9] the shipped tactile estimator's estimate of the boundary from touch (not privileged): the point
relative to the gripper (m), the outward normal and the direction toward the attached part (unit
vectors), world frame. Present only through ``velcro_rl.baselines.boundary_input.load``."""
BOUNDARY_ESTIMATE_DIM = 9

# Camera image, present only with ``camera_size > 0`` (the vision-greedy baseline).
RGBD = "rgbd"
"""[4, size, size] float32 from the fixed camera :data:`CAMERA`: RGB in [0, 1], then depth (m);
the strip drawn in one colour (``VelcroPhysics.rgbd``)."""
CAMERA = "overview"
"""The scene's fixed camera: 2 m from the origin, 41 degrees below the horizon, every test geometry in frame."""

# Sound, present only with ``microphone=True`` (the audio reward, ``velcro_rl.audio``).
AUDIO = "audio"
"""[round(audio_sample_rate * action_duration)] float32: the action's synthetic sound, hook releases over
room noise (``velcro_rl.envs.microphone``); zeros after a reset."""


class Outcome(enum.IntEnum):
    """How an episode ended (``Task.outcome``)."""

    RUNNING = 0
    SUCCESS = 1
    LOST_HOLD = 2
    DIVERGED = 3
    TIME_LIMIT = 4
