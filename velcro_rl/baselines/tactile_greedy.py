"""Tactile-greedy (the paper's section V-D): GeomGreedy acting on a boundary estimated from touch.

The policy never sees the privileged observations: each move it feeds the move's tactile block, the
gripper pose and the move it made to a trained :class:`~velcro_rl.baselines.estimator.BoundaryEstimator`
(its LSTM state carried through the episode), and gives :class:`~velcro_rl.baselines.GeomGreedy` the
estimated boundary point, normal and direction in place of the true ones.
"""

from __future__ import annotations

from pathlib import Path

import dm_env
import numpy as np
import torch

from velcro_rl.baselines.estimator import BoundaryEstimator, load_estimator, step_features
from velcro_rl.baselines.scripted import GeomGreedy
from velcro_rl.envs import spec

DEFAULT_ESTIMATOR = Path(__file__).resolve().parents[2] / "pretrained" / "tactile_estimator.pt"
"""The shipped estimator (``pretrained/tactile_estimator.pt``, see ``pretrained/README.md``)."""


class TactileGreedy:
    """GeomGreedy on the boundary estimated from the tactile and position history.

    Args:
      estimator: a :class:`BoundaryEstimator` or the path of a saved one (default: the shipped one).
      **greedy_kwargs: passed to :class:`GeomGreedy` (``peel_angle``, ``lead``, ...).
    """

    def __init__(self, estimator: BoundaryEstimator | str | Path | None = None, **greedy_kwargs):
        if estimator is None or isinstance(estimator, (str, Path)):
            estimator, _ = load_estimator(estimator or DEFAULT_ESTIMATOR)
        self.estimator = estimator.eval()
        self.greedy = GeomGreedy(**greedy_kwargs)
        self._state = None
        self._last_action: int | None = None
        self.last_estimate: dict | None = None

    def reset(self) -> None:
        self._state, self._last_action, self.last_estimate = None, None, None

    @torch.no_grad()
    def estimate(self, observation) -> dict:
        """Feed one observation; returns the boundary estimate (world frame) keyed like the privileged
        observations."""
        x = step_features(observation[spec.TACTILE], observation[spec.POSITION], self._last_action)
        (offset, normal, direction), self._state = self.estimator(torch.from_numpy(x)[None, None], self._state)
        grasp = np.asarray(observation[spec.POSITION][:3], np.float64)
        self.last_estimate = {
            spec.BOUNDARY_POINT: grasp + offset[0, 0].double().numpy() / 100.0,
            spec.BOUNDARY_NORMAL: normal[0, 0].double().numpy(),
            spec.BOUNDARY_DIRECTION: direction[0, 0].double().numpy(),
        }
        return self.last_estimate

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        if timestep.first():
            self.reset()
        visible = {k: v for k, v in timestep.observation.items() if k not in spec.PRIVILEGED_KEYS}
        observation = {**visible, **self.estimate(visible)}
        action = int(self.greedy(timestep._replace(observation=observation)))
        self._last_action = action
        return action
