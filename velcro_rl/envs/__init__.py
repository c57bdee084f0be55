"""The velcro peeling simulator as a dm_control domain, plus the TorchRL environment factory.

``load(name_or_geometry, seed=None, **params)`` gives a ``dm_control.rl.control.Environment``;
``test_set(case)`` the fixed test geometries; ``Geometry`` describes one surface.
"""

from velcro_rl.envs.geometry import CASE_SEEDS, CASE_SIZES, Geometry, GeometryDistribution, test_set
from velcro_rl.envs.model import ModelParams
from velcro_rl.envs.physics import VelcroPhysics
from velcro_rl.envs.registry import DISTRIBUTIONS, load, names
from velcro_rl.envs.task import TaskParams, VelcroPeel

__all__ = [
    "CASE_SEEDS",
    "CASE_SIZES",
    "DISTRIBUTIONS",
    "Geometry",
    "GeometryDistribution",
    "ModelParams",
    "TaskParams",
    "VelcroPeel",
    "VelcroPhysics",
    "load",
    "names",
    "test_set",
]
