"""Does the fixed camera see the peeling boundary? World points projected into its RGB-D image.

Vision-greedy's estimator reads one frame (:meth:`~velcro_rl.envs.physics.VelcroPhysics.rgbd`); the
paper blames its failures on self-occlusion, the flap and the gripper standing between the camera and
the boundary. This module measures that per frame: :class:`CameraView` projects a world point into the
image (a pinhole camera with MuJoCo's conventions: the camera looks along its own -z, image up is its
+y, ``fovy`` is the vertical field of view) and :meth:`CameraView.boundary_visible` compares the
point's depth with the depth buffer at its pixel: hidden when something is drawn more than
``tolerance`` in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_TOLERANCE_M = 0.03
"""Depth slack of the visibility test: a 96-pixel frame's pixel spans 1.8 cm of the scene and the
camera looks down at about 49 degrees, so the strip lying on the surface reads up to ~1.5 cm off the
boundary point's own depth within its pixel; anything more than 3 cm in front of it stands above it."""


@dataclass(frozen=True)
class CameraView:
    """A fixed camera's pose and field of view, read from a MuJoCo physics.

    Attributes:
      position: [3] world position of the camera.
      rotation: [3, 3] camera-to-world rotation (columns: the camera's x, y, z axes in the world).
      fovy_deg: vertical field of view (degrees).
    """

    position: np.ndarray
    rotation: np.ndarray
    fovy_deg: float

    @classmethod
    def of(cls, physics, camera: str) -> "CameraView":
        """The pose of ``camera`` in ``physics`` (after its last forward pass)."""
        cam_id = physics.model.name2id(camera, "camera")
        return cls(np.array(physics.data.cam_xpos[cam_id], np.float64),
                   np.array(physics.data.cam_xmat[cam_id], np.float64).reshape(3, 3),
                   float(physics.model.cam_fovy[cam_id]))

    def project(self, point: np.ndarray, size: int) -> tuple[float, float, float]:
        """``(column, row, depth)`` of a world ``point`` in a ``size`` x ``size`` frame: pixel
        coordinates from the top-left corner (continuous: pixel (i, j) spans [i, i + 1)), depth in
        metres along the view axis (what the depth buffer holds); depth <= 0 means behind the camera."""
        local = self.rotation.T @ (np.asarray(point, np.float64) - self.position)
        depth = -local[2]
        if depth <= 0:
            return float("nan"), float("nan"), float(depth)
        focal = 0.5 * size / np.tan(np.radians(self.fovy_deg) / 2)
        return 0.5 * size + focal * local[0] / depth, 0.5 * size - focal * local[1] / depth, float(depth)

    def boundary_visible(self, depth_image: np.ndarray, point: np.ndarray,
                         tolerance: float = DEFAULT_TOLERANCE_M) -> bool | None:
        """Whether ``point`` is seen in a frame whose depth buffer (metres, [size, size], top row
        first, as ``rgbd(size)[3]``) is ``depth_image``: None when it falls outside the frame."""
        size = int(depth_image.shape[-1])
        column, row, depth = self.project(point, size)
        if not (0 <= column < size and 0 <= row < size):
            return None
        return bool(float(depth_image[int(row), int(column)]) >= depth - tolerance)
