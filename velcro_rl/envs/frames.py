"""The grasp-aligned observation frame: the world turned by a multiple of 90 degrees about the vertical.

Why: the task is symmetric under quarter turns about the world's z axis. Yaw is drawn uniformly, the
offsets from a square, both tilts from the same range, and the six primitives map onto each other
(+x -> +y -> -x -> -y). A policy in world coordinates must learn the same peel four times, once per
heading quadrant. Learned agents settled on one horizontal axis pair and lifted elsewhere (README,
"Learning: touch matters").

The frame is chosen once per episode from the palm's heading at the grasp: the robot knows its own
wrist's yaw, and the authors' observation carried the pads' rotation matrices (REFERENCE.md section 3).
``turns = round(heading / 90 deg) mod 4``, so the strip's heading lies within 45 degrees of the
frame's +x. Observations are expressed in the frame, and the agent's action indices name the frame's
axes. Each action is still one of the six world-axis primitives, only relabelled, so the physics, the
reward and the blind policies are the same.

Rotations are about the world z axis through the origin, where the offsets' square is centred. The
symmetry is close, not exact. A quarter turn maps the tilt order Ry Rx onto Rx Ry, and the gripper's
hinge chain (x, then y, then z) onto another order. Neither changes a move: ``tests/test_frames.py``
checks the frame against the world move by move, on the same geometry.
"""

from __future__ import annotations

import math

import numpy as np

from velcro_rl.envs import spec

_QUARTER = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def turn_matrix(turns: int) -> np.ndarray:
    """``[3, 3]`` rotation by ``turns`` x 90 degrees about the world z axis (counter-clockwise)."""
    return np.linalg.matrix_power(_QUARTER, int(turns) % 4)


def heading_turns(heading: float) -> int:
    """Quarter turns (0-3) that bring a heading angle (rad, about +z from +x) within 45 degrees of +x."""
    if not math.isfinite(heading):
        raise ValueError(f"heading must be finite, got {heading!r}")
    return int(round(heading / (math.pi / 2))) % 4


def world_action(action: int, turns: int) -> int:
    """World primitive index for the frame's ``action`` index (the frame is the world turned by ``turns``)."""
    direction = turn_matrix(turns) @ np.asarray(spec.ACTION_DIRECTIONS[int(action)])
    for index, candidate in enumerate(spec.ACTION_DIRECTIONS):
        if np.allclose(direction, candidate):
            return index
    raise AssertionError("a quarter turn maps every primitive onto another")  # unreachable


def to_frame(vectors: np.ndarray, turns: int) -> np.ndarray:
    """World vectors ``[..., 3]`` expressed in the frame turned by ``turns``."""
    return np.asarray(vectors) @ turn_matrix(turns)  # row vectors: v @ R == (R^T v^T)^T


def tactile_to_frame(tactile: np.ndarray, turns: int) -> np.ndarray:
    """``[n, 12]`` tactile samples (force and torque of two fingers, world) in the turned frame."""
    n = tactile.shape[0]
    return to_frame(np.asarray(tactile).reshape(n, 4, 3), turns).reshape(n, spec.TACTILE_CHANNELS)


def pose_to_frame(pose: np.ndarray, turns: int) -> np.ndarray:
    """``[6]`` gripper pose (position and rotation vector, world) in the turned frame."""
    return to_frame(np.asarray(pose).reshape(2, 3), turns).reshape(6)
