"""Vision-greedy (the paper's section V-D): GeomGreedy acting on a boundary estimated from a camera.

Each move the policy reads the fixed camera's RGB-D image (observation ``rgbd``: the environment needs
``camera_size`` = the estimator's ``image_size``), has a trained
:class:`~velcro_rl.baselines.estimators.vision.VisionEstimator` estimate the boundary point, normal and
direction, and gives :class:`~velcro_rl.baselines.GeomGreedy` the estimate in place of the true,
privileged boundary, which it never sees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from velcro_rl.baselines.estimated_greedy import EstimatedGreedy
from velcro_rl.baselines.estimators.vision import VisionEstimator, load_vision_estimator
from velcro_rl.envs import spec
from velcro_rl.utils.resources import pretrained_path

DEFAULT_VISION_ESTIMATOR = pretrained_path("vision_estimator.pt")
"""The shipped estimator (``pretrained/vision_estimator.pt``, see ``pretrained/README.md``)."""


class VisionGreedy(EstimatedGreedy):
    """GeomGreedy on the boundary estimated from each camera image.

    Args:
      estimator: a :class:`VisionEstimator` or the path of a saved one (default: the shipped one).
      **greedy_kwargs: passed to :class:`GeomGreedy` (``peel_angle``, ``lead``, ...).
    """

    def __init__(self, estimator: VisionEstimator | str | Path | None = None, **greedy_kwargs):
        super().__init__(**greedy_kwargs)
        if estimator is None or isinstance(estimator, (str, Path)):
            estimator, _ = load_vision_estimator(estimator or DEFAULT_VISION_ESTIMATOR)
        self.estimator = estimator.eval()

    @property
    def camera_size(self) -> int:
        """The ``camera_size`` the environment must be loaded with."""
        return self.estimator.image_size

    @torch.no_grad()
    def estimate(self, observation) -> dict:
        """The boundary estimate (world frame) from one observation's ``rgbd`` image, keyed like the
        privileged observations."""
        if spec.RGBD not in observation:
            raise KeyError(f"vision-greedy needs the camera image: load the environment with "
                           f"camera_size={self.camera_size}")
        image = torch.as_tensor(np.asarray(observation[spec.RGBD], np.float32))[None]
        point_cm, normal, direction = self.estimator(image)
        return {
            spec.BOUNDARY_POINT: point_cm[0].double().numpy() / 100.0,
            spec.BOUNDARY_NORMAL: normal[0].double().numpy(),
            spec.BOUNDARY_DIRECTION: direction[0].double().numpy(),
        }
