"""Scripted policies of the paper (section V-D): callables from a ``dm_env.TimeStep`` to an action."""

from __future__ import annotations

import numpy as np
import dm_env

from velcro_rl.envs import spec

_DIRECTIONS = np.asarray(spec.ACTION_DIRECTIONS)


def best_aligned_action(direction: np.ndarray) -> int:
    """The primitive (index into ``spec.ACTION_DIRECTIONS``) best aligned with ``direction``."""
    return int(np.argmax(_DIRECTIONS @ np.asarray(direction, float)))


class GeomGreedy:
    """Pull between the surface tangent and the boundary normal, from the true peeling boundary.

    Needs ``privileged=True`` observations. The pull direction is ``normalize(w n + b)``: ``n`` the
    outward normal at the peeling boundary, ``b`` the tangent toward the part still attached
    (``w = 1`` is a 135 degree peel); the action is the primitive best aligned with it among those
    that lift off the surface (``a . n >= min_lift``): with only six axes to choose from, the best
    aligned one can otherwise point slightly into the surface on a tilted strip, which shears the
    strip instead of peeling it. If no primitive lifts enough, the one most along ``n`` is taken.

    Args:
      normal_weight: weight ``w`` of the normal against the tangent.
      min_lift: smallest normal component a chosen primitive must have.
    """

    def __init__(self, normal_weight: float = 1.0, min_lift: float = 0.2):
        self.normal_weight = float(normal_weight)
        self.min_lift = float(min_lift)

    def pull_direction(self, observation) -> np.ndarray:
        try:
            normal = np.asarray(observation[spec.BOUNDARY_NORMAL])
            tangent = np.asarray(observation[spec.BOUNDARY_DIRECTION])
        except KeyError:
            raise ValueError("GeomGreedy needs the privileged observations: load(..., privileged=True)") from None
        direction = self.normal_weight * normal + tangent
        return direction / np.linalg.norm(direction)

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        direction = self.pull_direction(timestep.observation)
        normal = np.asarray(timestep.observation[spec.BOUNDARY_NORMAL])
        lift = _DIRECTIONS @ normal
        if not (lift >= self.min_lift).any():
            return int(np.argmax(lift))
        return int(np.argmax(np.where(lift >= self.min_lift, _DIRECTIONS @ direction, -np.inf)))


class OpenLoop:
    """One random direction from the upper hemisphere per episode, the best-aligned action each step.

    Args:
      seed: seeds the per-episode directions.
    """

    def __init__(self, seed=None):
        self._rng = np.random.default_rng(seed)
        self.direction = None

    def reset(self) -> None:
        """Draws the next episode's direction (uniform on the upper unit hemisphere)."""
        v = self._rng.normal(size=3)
        v[2] = abs(v[2])
        self.direction = v / np.linalg.norm(v)

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        if timestep.first() or self.direction is None:
            self.reset()
        return best_aligned_action(self.direction)
