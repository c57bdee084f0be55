"""Scripted policies of the paper (section V-D): callables from a ``dm_env.TimeStep`` to an action."""

from __future__ import annotations

import dm_env
import numpy as np

from velcro_rl.envs import spec

_DIRECTIONS = np.asarray(spec.ACTION_DIRECTIONS)


def best_aligned_action(direction: np.ndarray) -> int:
    """The primitive (index into ``spec.ACTION_DIRECTIONS``) best aligned with ``direction``."""
    return int(np.argmax(_DIRECTIONS @ np.asarray(direction, float)))


class GeomGreedy:
    """Holds the flap at a steady peel angle, from the true peeling boundary (privileged observations).

    Peel mechanics (docs/simulator.md): an inextensible flap at angle ``theta`` from the surface ahead
    of the boundary on the handle's side (180 = folded back over the attached part) peels at
    ``F90 / (1 - cos theta)``; a straight lift (theta near 0) cannot peel at all. So the policy keeps
    the flap at ``peel_angle``: with ``B`` the boundary point, ``n`` the outward normal there, ``b``
    the tangent toward the attached part and ``G`` the grasp point, it wants the gripper on the ray
    ``B + r u``, ``u = cos(peel_angle) (-b) + sin(peel_angle) n``, a ``lead`` beyond the flap's
    length (``r = L + lead``), and takes the primitive best aligned with that target minus ``G``.
    The flap is as long as the peeled strip: ``L`` is the larger of ``|G - B|`` and the length at
    the episode's start plus the distance ``B`` has travelled since, so a slack flap is pulled
    taut rather than chased around (aiming at ``|G - B|`` alone, the gripper went back and forth
    over a slack flap until the time limit). Moving toward the target both pulls (the flap
    lengthens by the lead) and swings the flap back to ``peel_angle`` when the boundary has run
    ahead, or when a cylinder has turned the surface under it; a primitive that would itself drop
    the flap into the lower half of the band is not taken.

    Once the flap has fallen more than ``tolerance`` below ``peel_angle``, the policy swings it back:
    of the primitives toward the attached part that are not a lift (``a . b > 0`` and
    ``a . n < 0.8``), the one that raises the flap's angle most. With six axis-aligned primitives and a strip running diagonally to the world axes, the
    best-aligned primitive is otherwise the lift, and a lift at a falling angle peels ever faster
    ahead of the gripper (measured at 60 degrees without this rule: the flap fell from 65 to 32
    degrees in five primitives and the pinch let go).

    Args:
      peel_angle: flap angle theta to hold, in degrees (0, 180). 70 (docs/simulator.md): the lowest
        angle, so the shortest staircase of moves, whose peak pull stayed well under the pinch's
        limit on the test geometries; 60 lost holds, 80 needed up to 102 actions.
      lead: how far beyond its current distance from the boundary the target lies (m).
      tolerance: how far (degrees) the flap may fall below ``peel_angle`` before it is swung back;
        while heading for the target, moves that would take it there are avoided.
      step: length of one primitive (m); the task's ``delta``.
      repeat: the most primitives one decision may repeat (the macro-action env's ``tau``; 1 = one
        primitive per decision). The env repeats a primitive while the pull is weak, which on a
        taut strip means while the gripper stays inside the sphere of the flap's length around
        ``B`` (a slack flap). With ``repeat > 1`` each primitive is judged by where its repeats
        end (the first point on that sphere, or ``repeat`` primitives out) instead of by one step:
        judged by one step, a move toward the target on a slack flap ran on for up to ``repeat``
        primitives, past it, and the next decisions swung back and forth until the time limit
        (measured in the tau-8 macro env on 20 case-2 draws, ``studies/touch/demonstrator_macro.py``:
        12 peels judged by one step, 19 judged by where the repeats end).
    """

    def __init__(self, peel_angle: float = 70.0, lead: float = 0.015, tolerance: float = 10.0,
                 step: float = 0.015, repeat: int = 1):
        if not 0.0 < peel_angle < 180.0:
            raise ValueError(f"GeomGreedy.peel_angle must lie in (0, 180) degrees, got {peel_angle!r}")
        if not lead > 0.0:
            raise ValueError(f"GeomGreedy.lead must be positive, got {lead!r}")
        self.peel_angle = float(peel_angle)
        self.lead = float(lead)
        self.tolerance = float(tolerance)
        self.step = float(step)
        if int(repeat) < 1:
            raise ValueError(f"GeomGreedy.repeat must be >= 1, got {repeat!r}")
        self.repeat = int(repeat)
        self._flap_length = None
        self._last_point = None

    def flap_direction(self, observation) -> np.ndarray:
        """Unit direction ``u`` of the wanted flap, from the boundary toward the gripper."""
        _, normal, tangent = self._boundary(observation)
        theta = np.radians(self.peel_angle)
        return np.cos(theta) * -tangent + np.sin(theta) * normal

    def target(self, observation) -> np.ndarray:
        """Where the gripper heads: on the flap ray, ``lead`` beyond the flap's length (the larger
        of the gripper's distance from ``B`` and the length tracked through the episode)."""
        point, _, _ = self._boundary(observation)
        gripper = np.asarray(observation[spec.POSITION][:3], float)
        length = max(float(np.linalg.norm(gripper - point)), self._flap_length or 0.0)
        return point + (length + self.lead) * self.flap_direction(observation)

    def flap_angle(self, observation) -> float:
        """Current flap angle (degrees): of the grasp point seen from the boundary, from ``-b``."""
        point, normal, tangent = self._boundary(observation)
        return float(_flap_angles(np.asarray(observation[spec.POSITION][:3], float) - point, normal, tangent))

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        observation = timestep.observation
        gripper = np.asarray(observation[spec.POSITION][:3], float)
        point, normal, tangent = self._boundary(observation)
        if timestep.first() or self._flap_length is None:
            self._flap_length, self._last_point = float(np.linalg.norm(gripper - point)), point
        self._flap_length += float(np.linalg.norm(point - self._last_point))
        self._last_point = point
        # Where each primitive's decision ends, and the flap's angle there, seen from B as it is now.
        ends = self.decision_ends(gripper, point)
        after = _flap_angles(ends - point[None, :], normal, tangent)
        low = self.peel_angle - self.tolerance
        if _flap_angles(gripper - point, normal, tangent) < low:
            # Swing back: of the moves toward the attached part that are not a lift, the one that
            # raises the angle most.
            swing = (_DIRECTIONS @ tangent > 0.0) & (_DIRECTIONS @ normal < 0.8)
            if not swing.any():
                return best_aligned_action(tangent)
            return int(np.argmax(np.where(swing, after, -np.inf)))
        # Single primitives: the one best aligned with the target (the nearest end point, all moves
        # being one step long); repeated ones: the end point nearest to the target.
        target = self.target(observation)
        alignment = (_DIRECTIONS @ (target - gripper) if self.repeat == 1
                     else -np.linalg.norm(ends - target[None, :], axis=1))
        # Heading for the target, a primitive that would itself drop the flap into the lower half of
        # the band is not taken: on a short flap one primitive swings the angle by tens of degrees,
        # and heading for the target then alternated with swinging back (measured: 200 actions
        # without a hook broken). Half the band is the margin for the gripper's own tracking.
        keep = after >= self.peel_angle - 0.5 * self.tolerance
        if keep.any():
            alignment = np.where(keep, alignment, -np.inf)
        return int(np.argmax(alignment))

    def decision_ends(self, gripper: np.ndarray, point: np.ndarray) -> np.ndarray:
        """``[6, 3]``: where the gripper ends each primitive's decision. One step out, or with
        ``repeat > 1`` the first of up to ``repeat`` steps that leaves the sphere of the flap's
        length around ``point`` (where the pull turns strong and the env stops repeating)."""
        steps = np.arange(1, self.repeat + 1, dtype=float)
        path = gripper[None, None, :] + self.step * steps[None, :, None] * _DIRECTIONS[:, None, :]
        if self.repeat == 1:
            return path[:, 0]
        length = max(float(np.linalg.norm(gripper - point)), self._flap_length or 0.0)
        taut = np.linalg.norm(path - point[None, None, :], axis=-1) >= length
        taut[:, -1] = True
        return path[np.arange(len(_DIRECTIONS)), np.argmax(taut, axis=1)]

    @staticmethod
    def _boundary(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            return tuple(np.asarray(observation[key], float) for key in spec.PRIVILEGED_KEYS)
        except KeyError:
            raise ValueError("GeomGreedy needs the privileged observations: load(..., privileged=True)") from None


def _flap_angles(flap: np.ndarray, normal: np.ndarray, tangent: np.ndarray) -> np.ndarray:
    """Angle (degrees) of flap vector(s) from the boundary, measured from ``-tangent`` toward ``normal``."""
    return np.degrees(np.arctan2(flap @ normal, flap @ -tangent))


def upper_hemisphere_direction(rng: np.random.Generator) -> np.ndarray:
    """A unit vector drawn uniformly from the upper hemisphere (z >= 0)."""
    v = rng.normal(size=3)
    v[2] = abs(v[2])
    return v / np.linalg.norm(v)


class OpenLoop:
    """The paper's open-loop baseline: one direction per episode, followed as a straight line.

    At the start of each episode a direction ``u`` is drawn uniformly from the upper hemisphere.
    ``mode="ray"`` (the paper's definition, default): the policy keeps the commanded gripper
    position ``C`` (the start, plus ``step`` times every primitive taken) and each step takes the
    primitive that best closes the gap between ``C`` and the ray ``P0 + t u`` while advancing
    along it: the one best aligned with ``P0 + (t_C + step) u - C``, ``t_C`` the projection of
    ``C - P0`` on ``u``. The commanded path is a staircase around the ray. ``mode="axis"``: the
    single primitive best aligned with ``u``, every step.

    Args:
      seed: seeds the per-episode directions.
      mode: ``"ray"`` or ``"axis"``.
      step: length of one primitive (m); the task's ``delta``.
      direction: a fixed direction instead of a random one per episode (any non-zero vector).
    """

    def __init__(self, seed=None, mode: str = "ray", step: float = 0.015, direction=None):
        if mode not in ("ray", "axis"):
            raise ValueError(f"OpenLoop.mode must be 'ray' or 'axis', got {mode!r}")
        if not step > 0:
            raise ValueError(f"OpenLoop.step must be positive, got {step!r}")
        self._rng = np.random.default_rng(seed)
        self.mode = mode
        self.step = float(step)
        self._fixed = None
        if direction is not None:
            fixed = np.asarray(direction, float)
            if fixed.shape != (3,) or not np.isfinite(fixed).all() or not np.linalg.norm(fixed) > 0:
                raise ValueError(f"OpenLoop.direction must be a non-zero 3-vector, got {direction!r}")
            self._fixed = fixed / np.linalg.norm(fixed)
        self.direction = None
        self._start = None
        self._commanded = None

    def reset(self, position=None) -> None:
        """Starts an episode: draws its direction (unless fixed) and anchors the ray at ``position``."""
        self.direction = self._fixed if self._fixed is not None else upper_hemisphere_direction(self._rng)
        self._start = None if position is None else np.asarray(position, float).copy()
        self._commanded = None if position is None else self._start.copy()

    def __call__(self, timestep: dm_env.TimeStep) -> int:
        if timestep.first() or self.direction is None:
            self.reset(np.asarray(timestep.observation[spec.POSITION][:3], float))
        if self.mode == "axis":
            return best_aligned_action(self.direction)
        progress = max(0.0, float((self._commanded - self._start) @ self.direction))
        goal = self._start + (progress + self.step) * self.direction
        action = best_aligned_action(goal - self._commanded)
        self._commanded = self._commanded + self.step * _DIRECTIONS[action]
        return action
