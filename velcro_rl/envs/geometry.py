"""Surface geometries the velcro strip is stuck on, their validation, samplers and the fixed test sets.

A :class:`Geometry` places the strip's handle-end origin at ``offset`` and rotates the strip frame by
``R = Ry(theta_y) @ Rx(theta_x) @ Rz(theta_z)`` about that origin (the authors' convention, so their
published geometries replay unchanged). In the strip frame the strip runs along +x, its width along y
and the outward surface normal at the origin is +z.

Surface kinds (strip frame, arc length ``s`` along the strip):

* ``flat``: the plane z = 0.
* ``cylinder``: radius ``radius``, axis parallel to y through (0, 0, -radius); the strip starts on top
  and wraps down along +x.
* ``cuboid``: the top face z = 0 up to the edge at x = ``edge``, then down the side face x = ``edge``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

KINDS = ("flat", "cylinder", "cuboid")


def rotation_matrix(euler: Sequence[float]) -> np.ndarray:
    """``Ry(theta_y) @ Rx(theta_x) @ Rz(theta_z)`` for ``euler = (theta_x, theta_y, theta_z)``."""
    tx, ty, tz = euler
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return ry @ rx @ rz


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Where and on what the strip is stuck.

    Attributes:
      kind: ``"flat"``, ``"cylinder"`` or ``"cuboid"``.
      offset: translation (m) of the strip's handle-end origin in the world frame.
      euler: ``(theta_x, theta_y, theta_z)`` in rad, applied as ``Ry @ Rx @ Rz`` about the origin.
        Tilts (theta_x, theta_y) must lie within +-pi/3 so the handle's tab stays graspable from above.
      radius: cylinder radius in m (ignored for other kinds; must be >= 0.2 m for a cylinder).
      edge: for ``cuboid``, distance (m) from the origin to the edge where the surface turns down.

    Raises:
      ValueError: naming the offending field, for any invalid value.
    """

    kind: str = "flat"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 1.0
    edge: float = 0.35

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"Geometry.kind must be one of {KINDS}, got {self.kind!r}")
        for name in ("offset", "euler"):
            value = getattr(self, name)
            try:
                value = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"Geometry.{name} must be 3 numbers, got {getattr(self, name)!r}") from None
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"Geometry.{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if max(abs(v) for v in self.offset) > 10.0:
            raise ValueError(f"Geometry.offset must lie within 10 m of the origin, got {self.offset}")
        if abs(self.euler[0]) > math.pi / 3 or abs(self.euler[1]) > math.pi / 3:
            raise ValueError(f"Geometry.euler tilts (theta_x, theta_y) must be within +-pi/3, got {self.euler}")
        for name in ("radius", "edge"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Geometry.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.kind == "cylinder" and not 0.2 <= self.radius <= 100.0:
            raise ValueError(f"Geometry.radius must be in [0.2, 100] m for a cylinder, got {self.radius}")
        if self.kind == "cuboid" and not 0.05 <= self.edge <= 5.0:
            raise ValueError(f"Geometry.edge must be in [0.05, 5] m for a cuboid, got {self.edge}")

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation from the strip frame to the world frame."""
        return rotation_matrix(self.euler)

    def surface_frame(self, s: np.ndarray, y: np.ndarray, height: float = 0.0):
        """Surface points and frames at arc lengths ``s`` and lateral positions ``y`` (strip frame).

        Args:
          s: arc lengths along the strip (m), any shape.
          y: lateral positions (m), broadcastable with ``s``.
          height: distance along the outward normal above the surface.

        Returns:
          ``(point, tangent, normal)`` in the world frame, each of shape ``s.shape + (3,)``; ``tangent``
          points along the strip toward increasing ``s``.
        """
        s, y = np.broadcast_arrays(np.asarray(s, float), np.asarray(y, float))
        zeros, ones = np.zeros_like(s), np.ones_like(s)
        if self.kind == "flat":
            p = np.stack([s, y, zeros], -1)
            t = np.stack([ones, zeros, zeros], -1)
            n = np.stack([zeros, zeros, ones], -1)
        elif self.kind == "cylinder":
            phi = s / self.radius
            n = np.stack([np.sin(phi), zeros, np.cos(phi)], -1)
            t = np.stack([np.cos(phi), zeros, -np.sin(phi)], -1)
            p = np.stack([self.radius * np.sin(phi), y, self.radius * (np.cos(phi) - 1.0)], -1)
        else:  # cuboid
            top = s <= self.edge
            p = np.stack([np.where(top, s, self.edge), y, np.where(top, 0.0, self.edge - s)], -1)
            t = np.stack([np.where(top, 1.0, 0.0), zeros, np.where(top, 0.0, -1.0)], -1)
            n = np.stack([np.where(top, 0.0, 1.0), zeros, np.where(top, 1.0, 0.0)], -1)
        p = p + height * n
        rot = self.rotation
        offset = np.asarray(self.offset)
        return p @ rot.T + offset, t @ rot.T, n @ rot.T


# --------------------------------------------------------------------------------------------------
# Samplers (REFERENCE.md section 2: the authors' ranges) and the fixed test sets.


@dataclasses.dataclass(frozen=True)
class GeometryDistribution:
    """A distribution over geometries; every range is a configurable default.

    Attributes:
      cylinder_probability: chance that a sample is a cylinder (else flat).
      translation: half-width (m) of the uniform x and y translation of the origin.
      tilt: half-width (rad) of the uniform theta_x and theta_y; 0 disables tilt.
      yaw: half-width (rad) of the uniform theta_z.
      radius: ``(low, high)`` of the uniform cylinder radius (m).
      cuboid_probability: chance of a cuboid edge (drawn after the cylinder choice fails).
      edge: ``(low, high)`` of the uniform cuboid edge distance (m).
    """

    cylinder_probability: float = 0.0
    translation: float = 0.2
    tilt: float = 0.0
    yaw: float = math.pi
    radius: tuple[float, float] = (0.6, 1.2)
    cuboid_probability: float = 0.0
    edge: tuple[float, float] = (0.2, 0.5)

    def __post_init__(self):
        for name in ("cylinder_probability", "cuboid_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"GeometryDistribution.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("translation", "tilt", "yaw"):
            if getattr(self, name) < 0:
                raise ValueError(f"GeometryDistribution.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("radius", "edge"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"GeometryDistribution.{name} must satisfy 0 < low <= high, got {(low, high)}")

    def sample(self, rng: np.random.Generator) -> Geometry:
        """Draws one geometry with ``rng`` (a fixed number of draws per sample, so streams stay aligned)."""
        u = rng.uniform(size=8)
        offset = ((2 * u[0] - 1) * self.translation, (2 * u[1] - 1) * self.translation, 0.0)
        euler = ((2 * u[2] - 1) * self.tilt, (2 * u[3] - 1) * self.tilt, (2 * u[4] - 1) * self.yaw)
        if u[5] < self.cylinder_probability:
            radius = self.radius[0] + u[6] * (self.radius[1] - self.radius[0])
            return Geometry("cylinder", offset, euler, radius=radius)
        if u[7] < self.cuboid_probability:
            edge = self.edge[0] + u[6] * (self.edge[1] - self.edge[0])
            return Geometry("cuboid", offset, euler, edge=edge)
        return Geometry("flat", offset, euler)


#: The test-case distributions of the paper (REFERENCE.md section 2).
CASE_DISTRIBUTIONS = {
    1: GeometryDistribution(tilt=0.0),
    2: GeometryDistribution(tilt=math.pi / 4),
    3: GeometryDistribution(tilt=math.pi / 4, cylinder_probability=0.5),
}
#: Paper sizes of the test sets.
CASE_SIZES = {1: 500, 2: 500, 3: 1000}
#: Documented seeds of the fixed test sets (``numpy.random.default_rng(seed)``, PCG64, identical on
#: every platform). Training and validation seeds must avoid them (see ``registry``).
CASE_SEEDS = {1: 2021_0001, 2: 2021_0002, 3: 2021_0003}


def test_set(case: int) -> list[Geometry]:
    """The fixed geometries of test case 1, 2 or 3 (500, 500, 1000 geometries).

    Generated from :data:`CASE_SEEDS` with :meth:`GeometryDistribution.sample`, so they are identical on
    every machine; the first N of a set are the same whatever N is used.
    """
    if case not in CASE_DISTRIBUTIONS:
        raise ValueError(f"test case must be 1, 2 or 3, got {case!r}")
    rng = np.random.default_rng(CASE_SEEDS[case])
    return [CASE_DISTRIBUTIONS[case].sample(rng) for _ in range(CASE_SIZES[case])]


test_set.__test__ = False  # not a pytest test despite the name


def geometry_to_dict(geometry: Any) -> Any:
    """JSON-ready description of a geometry (a dataclass, a registry name or anything else)."""
    if dataclasses.is_dataclass(geometry) and not isinstance(geometry, type):
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(geometry).items()}
    if isinstance(geometry, (str, int, float, bool)) or geometry is None:
        return geometry
    return repr(geometry)


def geometries_from_json(path: str | os.PathLike) -> list[Geometry]:
    """The geometries of a JSON file: a list of objects with the fields of :class:`Geometry`
    (``kind``, ``offset``, ``euler``, ``radius``, ``edge``; omitted ones take their defaults), e.g.
    ``[{"kind": "cylinder", "offset": [0.1, 0, 0], "euler": [0.2, -0.3, 1.0], "radius": 0.8}]``.

    Raises:
        ValueError: the file is not such a list, or an entry has an unknown or invalid field; the
            message names the file, the entry's index and the field.
    """
    try:
        entries = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: cannot read a JSON list of geometries: {err}") from err
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: expected a non-empty JSON list of geometries, got {type(entries).__name__}")
    fields = {f.name for f in dataclasses.fields(Geometry)}
    out = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: entry {i} must be an object with fields {sorted(fields)}, got {entry!r}")
        unknown = sorted(set(entry) - fields)
        if unknown:
            raise ValueError(f"{path}: entry {i} has unknown field(s) {unknown}; the fields are {sorted(fields)}")
        try:
            out.append(Geometry(**entry))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: entry {i}: {err}") from None
    return out
