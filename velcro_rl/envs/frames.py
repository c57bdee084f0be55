"""The grasp-aligned observation frame: the world turned by a multiple of 90 degrees about the vertical.

Why: the task is symmetric under quarter turns about the world's z axis. Yaw is drawn uniformly, the
offsets from a square, both tilts from the same range, and the six primitives map onto each other
(+x -> +y -> -x -> -y). A policy in world coordinates must learn the same peel four times, once per
heading quadrant. Learned agents settled on one horizontal axis pair and lifted elsewhere (docs/results/learning.md).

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
_TURNS = tuple(np.linalg.matrix_power(_QUARTER, k) for k in range(4))


def _relabelling(turns: int) -> tuple[int, ...]:
    directions = np.asarray(spec.ACTION_DIRECTIONS)
    turned = directions @ _TURNS[turns].T  # each row: the frame's primitive in world coordinates
    return tuple(int(np.flatnonzero(np.all(np.isclose(directions, d), axis=1))[0]) for d in turned)


# Built once: the simulator step looks actions up here instead of turning and matching vectors.
_WORLD_ACTION = tuple(_relabelling(k) for k in range(4))


def turn_matrix(turns: int) -> np.ndarray:
    """``[3, 3]`` rotation by ``turns`` x 90 degrees about the world z axis (counter-clockwise)."""
    return _TURNS[int(turns) % 4].copy()


def heading_turns(heading: float) -> int:
    """Quarter turns (0-3) that bring a heading angle (rad, about +z from +x) within 45 degrees of +x."""
    if not math.isfinite(heading):
        raise ValueError(f"heading must be finite, got {heading!r}")
    return int(round(heading / (math.pi / 2))) % 4


def world_action(action: int, turns: int) -> int:
    """World primitive index for the frame's ``action`` index (the frame is the world turned by ``turns``)."""
    return _WORLD_ACTION[int(turns) % 4][int(action)]


def to_frame(vectors: np.ndarray, turns: int) -> np.ndarray:
    """World vectors ``[..., 3]`` expressed in the frame turned by ``turns`` (a new array)."""
    turns = int(turns) % 4
    if turns == 0:  # the world frame, the default: no arithmetic on the step's path
        return np.array(vectors, dtype=float)
    return np.asarray(vectors) @ _TURNS[turns]  # row vectors: v @ R == (R^T v^T)^T


def tactile_to_frame(tactile: np.ndarray, turns: int) -> np.ndarray:
    """``[n, 12]`` tactile samples (force and torque of two fingers, world) in the turned frame."""
    n = tactile.shape[0]
    return to_frame(np.asarray(tactile).reshape(n, 4, 3), turns).reshape(n, spec.TACTILE_CHANNELS)


def pose_to_frame(pose: np.ndarray, turns: int) -> np.ndarray:
    """``[6]`` gripper pose (position, world, and the hinge deviations from the grasp, spec.POSITION) in
    the turned frame; the three deviations turn as a vector, close for the small angles of a peel
    (``tests/test_frames.py`` compares the two frames move by move)."""
    return to_frame(np.asarray(pose).reshape(2, 3), turns).reshape(6)
