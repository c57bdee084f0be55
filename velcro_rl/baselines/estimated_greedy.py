"""GeomGreedy on an estimated boundary: the shared body of tactile-greedy and vision-greedy."""

from __future__ import annotations

import dm_env

from velcro_rl.baselines.scripted import GeomGreedy
from velcro_rl.envs import spec


class EstimatedGreedy:
    """GeomGreedy acting on :meth:`estimate`'s boundary in place of the true, privileged one, which
    it never sees (the privileged keys are dropped from every observation first).

    Subclasses implement :meth:`estimate` (and extend :meth:`reset` if they keep a state).

    Args:
      **greedy_kwargs: passed to :class:`GeomGreedy` (``peel_angle``, ``lead``, ...).
    """

    def __init__(self, **greedy_kwargs):
        self.greedy = GeomGreedy(**greedy_kwargs)
        self.last_estimate: dict | None = None
        self.last_action: int | None = None

    def reset(self) -> None:
        self.last_estimate, self.last_action = None, None

    def estimate(self, observation) -> dict:
        """The boundary estimate (world frame) from one observation, keyed like the privileged
        observations (``spec.PRIVILEGED_KEYS``)."""
        raise NotImplementedError

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        if timestep.first():
            self.reset()
        visible = {k: v for k, v in timestep.observation.items() if k not in spec.PRIVILEGED_KEYS}
        self.last_estimate = self.estimate(visible)
        action = int(self.greedy(timestep._replace(observation={**visible, **self.last_estimate})))
        self.last_action = action
        return action
