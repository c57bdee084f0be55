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

    Needs ``privileged=True`` observations. The wanted flap direction is ``d = normalize(w n + b)``:
    ``n`` the outward normal at the peeling boundary ``B``, ``b`` the tangent toward the part still
    attached. ``w = 1`` (the authors' choice) is a 135 degree peel; the default ``w = 2``, a 117 degree
    peel, keeps the chosen axis further off the surface when only six axes are available.

    Each step the policy looks at where the gripper is seen from ``B`` (its angle ``phi`` from ``b``
    toward ``n``, in the plane of the two):

    * while the gripper is near the boundary (closer than ``steer_distance``), or ``phi`` lies in
      ``cone`` (the flap runs inside the peeling cone), it pulls along ``d``: the primitive best
      aligned with ``d`` among those that lift off the surface (``a . n >= min_lift``; with only six
      axes the best aligned one can otherwise point slightly into a tilted surface, which shears the
      strip instead of peeling it);
    * otherwise (after a long peel the boundary has run far from the gripper, or the strip wraps over
      a cylinder and ``d`` has turned with the surface) it steers: it moves toward the point
      ``B + (r + reach) d``, ``r`` the gripper's distance from ``B``, which swings the flap back
      into the cone while still pulling. Without steering (``steer=False``) the gripper keeps
      moving along ``d`` and ends up dragging a long flap at a grazing angle, which loses the strip.

    Args:
      normal_weight: weight ``w`` of the normal against the tangent.
      min_lift: smallest normal component a chosen primitive must have when pulling along ``d``.
      steer: steer the flap back into the cone (see above).
      reach: how far beyond its current distance from the boundary the steered target lies (m).
      cone: ``(low, high)`` degrees of ``phi`` in which the policy pulls along ``d``.
      steer_distance: no steering while the gripper is closer than this to the boundary (m).
    """

    def __init__(self, normal_weight: float = 2.0, min_lift: float = 0.2, steer: bool = True,
                 reach: float = 0.05, cone: tuple[float, float] = (15.0, 110.0), steer_distance: float = 0.1):
        if not 0.0 <= cone[0] < cone[1] <= 180.0:
            raise ValueError(f"GeomGreedy.cone must satisfy 0 <= low < high <= 180 degrees, got {cone!r}")
        self.normal_weight = float(normal_weight)
        self.min_lift = float(min_lift)
        self.steer = bool(steer)
        self.reach = float(reach)
        self.cone = (float(cone[0]), float(cone[1]))
        self.steer_distance = float(steer_distance)

    def pull_direction(self, observation) -> np.ndarray:
        """Unit wanted flap direction ``d`` at the boundary."""
        _, normal, tangent = self._boundary(observation)
        return self._direction(normal, tangent)

    def steering_motion(self, observation) -> np.ndarray | None:
        """The steering move (not normalised), or None when the policy pulls along ``d``."""
        point, normal, tangent = self._boundary(observation)
        return self._steering(point, normal, tangent, np.asarray(observation[spec.POSITION][:3]))

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        point, normal, tangent = self._boundary(timestep.observation)
        motion = self._steering(point, normal, tangent, np.asarray(timestep.observation[spec.POSITION][:3]))
        if motion is not None:
            return best_aligned_action(motion)
        lift = _DIRECTIONS @ normal
        if not (lift >= self.min_lift).any():
            return int(np.argmax(lift))
        direction = self._direction(normal, tangent)
        return int(np.argmax(np.where(lift >= self.min_lift, _DIRECTIONS @ direction, -np.inf)))

    def _direction(self, normal: np.ndarray, tangent: np.ndarray) -> np.ndarray:
        direction = self.normal_weight * normal + tangent
        return direction / np.linalg.norm(direction)

    def _steering(self, point, normal, tangent, gripper) -> np.ndarray | None:
        if not self.steer:
            return None
        to_gripper = gripper - point
        distance = np.linalg.norm(to_gripper)
        phi = np.degrees(np.arctan2(to_gripper @ normal, to_gripper @ tangent))
        if distance < self.steer_distance or self.cone[0] <= phi <= self.cone[1]:
            return None
        return self._direction(normal, tangent) * (distance + self.reach) - to_gripper

    @staticmethod
    def _boundary(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            return tuple(np.asarray(observation[key], float) for key in spec.PRIVILEGED_KEYS)
        except KeyError:
            raise ValueError("GeomGreedy needs the privileged observations: load(..., privileged=True)") from None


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
