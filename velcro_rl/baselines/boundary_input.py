"""The tactile estimator's boundary estimate as an observation: a learned agent's extra input.

Beyond the paper (issue "The paper's method at the paper's level", item 7): how much does a learned
agent gain from a supervised touch representation? :class:`BoundaryEstimateEnvironment` runs the
shipped :class:`~velcro_rl.baselines.estimators.tactile.BoundaryEstimator` (the one tactile-greedy
uses) on every primitive move, its LSTM state carried through the episode as tactile-greedy carries
it, and adds its estimate to the observations as ``boundary_estimate`` ``[9]``: the boundary point
relative to the gripper (m), the outward normal and the direction toward the attached part (unit
vectors), world frame. Nothing else changes (physics, rewards, the other observations).

Train and evaluate with it through the loader (``env_factory``) and the Q-network's extra input::

    python -m velcro_rl.train env_factory=velcro_rl.baselines.boundary_input:load \\
        agent.qnet.use_boundary_estimate=true

The evaluation app reads the run's ``env_factory`` from its checkpoint, so a checkpoint of such a run
evaluates through the same loader.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import torch
from dm_control.rl import control
from dm_env import specs

from velcro_rl.baselines.estimators.tactile import BoundaryEstimator, load_estimator, step_features
from velcro_rl.envs import spec
from velcro_rl.envs.registry import load as load_simulator
from velcro_rl.utils.resources import pretrained_path

BOUNDARY_ESTIMATE, ESTIMATE_DIM = spec.BOUNDARY_ESTIMATE, spec.BOUNDARY_ESTIMATE_DIM
"""The observation (``velcro_rl.envs.spec``); the episode's first estimate is made from the grasp pose
and a zero tactile block, as tactile-greedy's."""
DEFAULT_ESTIMATOR = pretrained_path("tactile_estimator.pt")


class BoundaryEstimateEnvironment(control.Environment):
    """A velcro ``control.Environment`` whose observations carry the tactile estimator's estimate.

    Args:
        inner: the simulator's environment (``velcro_rl.envs.load``), world frame (``grasp_frame``
            turns the observations the estimator was not trained on, and is refused).
        estimator: a :class:`BoundaryEstimator` or the path of a saved one (default: the shipped one).
    """

    def __init__(self, inner: control.Environment, estimator: BoundaryEstimator | str | Path | None = None):
        # control.Environment.__init__ is not called: every dm_env call goes to ``inner``.
        if getattr(getattr(inner.task, "params", None), "grasp_frame", False):
            raise ValueError("boundary_estimate: the tactile estimator reads world-frame observations; "
                             "grasp_frame=True turns them")
        if estimator is None or isinstance(estimator, (str, Path)):
            estimator, _ = load_estimator(estimator or DEFAULT_ESTIMATOR)
        self._inner = inner
        self.estimator = estimator.eval()
        self._state = None

    @property
    def physics(self):
        return self._inner.physics

    @property
    def task(self):
        return self._inner.task

    @property
    def _reset_next_step(self) -> bool:
        return self._inner._reset_next_step

    def action_spec(self):
        return self._inner.action_spec()

    def observation_spec(self):
        out = collections.OrderedDict(self._inner.observation_spec())
        out[BOUNDARY_ESTIMATE] = specs.Array((ESTIMATE_DIM,), np.float64, BOUNDARY_ESTIMATE)
        return out

    def reset(self):
        self._state = None
        return self._with_estimate(self._inner.reset(), previous_action=None)

    def step(self, action):
        if self._inner._reset_next_step:
            return self.reset()
        return self._with_estimate(self._inner.step(action), previous_action=int(np.asarray(action).reshape(-1)[0]))

    def close(self) -> None:
        self._inner.close()

    @torch.no_grad()
    def _with_estimate(self, timestep, previous_action: int | None):
        obs = timestep.observation
        x = step_features(obs[spec.TACTILE], obs[spec.POSITION], previous_action)
        (offset, normal, direction), self._state = self.estimator(torch.from_numpy(x)[None, None], self._state)
        estimate = torch.cat([offset[0, 0] / 100.0, normal[0, 0], direction[0, 0]]).double().numpy()
        obs = collections.OrderedDict(obs)
        obs[BOUNDARY_ESTIMATE] = estimate
        return timestep._replace(observation=obs)


def load(name_or_geometry, seed=None, *, estimator: str | Path | None = None, **params) -> BoundaryEstimateEnvironment:
    """``velcro_rl.envs.load`` plus the boundary estimate (an ``env_factory`` for training and evaluation)."""
    return BoundaryEstimateEnvironment(load_simulator(name_or_geometry, seed=seed, **params), estimator)
