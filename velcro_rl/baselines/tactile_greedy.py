"""Tactile-greedy (the paper's section V-D): GeomGreedy acting on a boundary estimated from touch.

The policy never sees the privileged observations: each move it feeds the move's tactile block, the
gripper pose and the move it made to a trained :class:`~velcro_rl.baselines.estimators.tactile.BoundaryEstimator`
(its LSTM state carried through the episode), and gives :class:`~velcro_rl.baselines.GeomGreedy` the
estimated boundary point, normal and direction in place of the true ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from velcro_rl.baselines.estimated_greedy import EstimatedGreedy
from velcro_rl.baselines.estimators.tactile import (
    BoundaryEstimator,
    load_estimator,
    step_features,
)
from velcro_rl.envs import spec
from velcro_rl.utils.resources import pretrained_path

DEFAULT_ESTIMATOR = pretrained_path("tactile_estimator.pt")
"""The shipped estimator (``pretrained/tactile_estimator.pt``, see ``pretrained/README.md``)."""


class TactileGreedy(EstimatedGreedy):
    """GeomGreedy on the boundary estimated from the tactile and position history.

    Args:
      estimator: a :class:`BoundaryEstimator` or the path of a saved one (default: the shipped one).
      **greedy_kwargs: passed to :class:`GeomGreedy` (``peel_angle``, ``lead``, ...).
    """

    def __init__(self, estimator: BoundaryEstimator | str | Path | None = None, **greedy_kwargs):
        super().__init__(**greedy_kwargs)
        if estimator is None or isinstance(estimator, (str, Path)):
            estimator, _ = load_estimator(estimator or DEFAULT_ESTIMATOR)
        self.estimator = estimator.eval()
        self._state = None

    def reset(self) -> None:
        super().reset()
        self._state = None

    @torch.no_grad()
    def estimate(self, observation) -> dict:
        """Feed one observation (and the move that led to it); returns the boundary estimate (world
        frame) keyed like the privileged observations."""
        x = step_features(observation[spec.TACTILE], observation[spec.POSITION], self.last_action)
        (offset, normal, direction), self._state = self.estimator(torch.from_numpy(x)[None, None], self._state)
        grasp = np.asarray(observation[spec.POSITION][:3], np.float64)
        return {
            spec.BOUNDARY_POINT: grasp + offset[0, 0].double().numpy() / 100.0,
            spec.BOUNDARY_NORMAL: normal[0, 0].double().numpy(),
            spec.BOUNDARY_DIRECTION: direction[0, 0].double().numpy(),
        }
