"""The pinch: how much load two flat pads squeezing the handle's tab carry before it slips or tips out.

The gripper's two pads squeeze the tab with ``squeeze`` newtons each along the closing axis (the
palm's y axis). In the simulator the tab is welded to the palm, and this module decides from the
load the weld carries whether a real pinch would still hold it. The load is the force ``f`` and
torque ``t`` the handle passes to the palm at the pinch centre, in the palm's frame.

* Slip: each pad is a patch of Coulomb friction (coefficient ``friction``) pressed with ``squeeze``.
  Its limit surface for a force in the pad plane and a torque about the pad normal is approximated
  by the ellipsoid ``(f_t / f_max)^2 + (t_n / t_max)^2 <= 1`` (Howe and Cutkosky, "Practical
  force-motion models for sliding manipulation", IJRR 1996), with ``f_max = friction * squeeze``
  and ``t_max = friction * squeeze * r``, ``r`` the mean distance of the patch from its centre
  (uniform pressure). The two pads share the load equally: ``f_t = |(f_x, f_z)| / 2``,
  ``t_n = |t_y| / 2``.
* Tipping: a torque about an axis in the pad plane is carried by shifting each pad's pressure
  toward one edge; the two pads together carry at most ``2 * squeeze * a`` (``a`` the patch's half
  extent across that axis) before an edge lifts off and the tab rolls out.
* A force along the closing axis pushes the tab against one pad; a parallel gripper's linked
  fingers carry it, so it does not count.

``load`` is the larger of the two ratios; the hold is lost once it exceeds 1. A straight pull
along the pads thus slips at ``2 * friction * squeeze`` (156 N with the defaults).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


def mean_patch_radius(half_x: float, half_z: float, samples: int = 200) -> float:
    """Mean distance from its centre of a uniformly pressed rectangle ``2 half_x`` by ``2 half_z``."""
    u = (np.arange(samples) + 0.5) / samples * 2.0 - 1.0
    x, z = np.meshgrid(half_x * u, half_z * u)
    return float(np.sqrt(x * x + z * z).mean())


@dataclasses.dataclass(frozen=True)
class Pinch:
    """Holding limit of a two-pad pinch (module docstring).

    Attributes:
      squeeze: N each pad presses on the tab.
      friction: Coulomb coefficient between pad and tab.
      half_size: half extents (m) of each pad's contact patch along the palm's x and z axes.
    """

    squeeze: float
    friction: float
    half_size: tuple[float, float]

    def __post_init__(self):
        for name in ("squeeze", "friction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Pinch.{name} must be a positive finite number, got {value!r}")
        if len(self.half_size) != 2 or not all(math.isfinite(h) and h > 0 for h in self.half_size):
            raise ValueError(f"Pinch.half_size must be two positive numbers, got {self.half_size!r}")
        object.__setattr__(self, "_radius", mean_patch_radius(*self.half_size))

    @property
    def slip_force(self) -> float:
        """N: the largest pure force along the pads that the pinch carries."""
        return 2.0 * self.friction * self.squeeze

    @property
    def slip_torque(self) -> float:
        """N m: the largest pure torque about the closing axis that the pinch carries."""
        return 2.0 * self.friction * self.squeeze * self._radius

    def load(self, force: np.ndarray, torque: np.ndarray) -> float:
        """How close the load (palm frame, at the pinch centre) is to the limit: >1 slips or tips."""
        tangential = math.hypot(force[0], force[2])
        slip = math.hypot(tangential / self.slip_force, torque[1] / self.slip_torque)
        tip_x = abs(torque[0]) / (2.0 * self.squeeze * self.half_size[1])
        tip_z = abs(torque[2]) / (2.0 * self.squeeze * self.half_size[0])
        return max(slip, tip_x, tip_z)

    def finger_wrenches(self, force: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """[2, 6] force and torque about each fingertip that the tab exerts on the two pads (left
        pad on the palm's +y side), palm frame. Each carries half the load,
        acting at its centre, plus its squeeze, which pushes the pads apart; the squeezes cancel
        in the sum, and the two wrenches add up to the load about the pinch centre."""
        out = np.empty((2, 6))
        half_force, half_torque = 0.5 * np.asarray(force, float), 0.5 * np.asarray(torque, float)
        for side, sign in ((0, 1.0), (1, -1.0)):
            out[side, :3] = half_force
            out[side, 1] += sign * self.squeeze
            out[side, 3:] = half_torque
        return out
