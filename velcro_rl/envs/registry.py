"""Named velcro environments and ``load``."""

from __future__ import annotations

import dataclasses
import math

from dm_control.rl import control

from velcro_rl.envs.geometry import CASE_DISTRIBUTIONS, GeometryDistribution
from velcro_rl.envs.model import ModelParams
from velcro_rl.envs.task import GeometrySource, TaskParams, make_environment

#: Geometry distributions of the named environments; each episode draws a new geometry.
DISTRIBUTIONS: dict[str, GeometryDistribution] = {
    "flat": CASE_DISTRIBUTIONS[1],
    "tilted": CASE_DISTRIBUTIONS[2],
    "cylinder": GeometryDistribution(tilt=math.pi / 4, cylinder_probability=1.0),
    "cuboid": GeometryDistribution(tilt=math.pi / 4, cuboid_probability=1.0),
    "case1": CASE_DISTRIBUTIONS[1],
    "case2": CASE_DISTRIBUTIONS[2],
    "case3": CASE_DISTRIBUTIONS[3],
    "train": CASE_DISTRIBUTIONS[3],
}

_TASK_FIELDS = {f.name for f in dataclasses.fields(TaskParams)}
_MODEL_FIELDS = {f.name for f in dataclasses.fields(ModelParams)} - {"timestep"}


def names() -> list[str]:
    """Names accepted by :func:`load`."""
    return sorted(DISTRIBUTIONS)


def load(name_or_geometry: str | GeometrySource, seed=None, **kwargs) -> control.Environment:
    """A velcro peeling ``dm_control`` environment.

    Args:
      name_or_geometry: a name from :func:`names` (the geometry is redrawn every episode from
        ``seed``), an explicit :class:`Geometry` (used every episode), a
        :class:`GeometryDistribution`, or a callable ``rng -> Geometry``.
      seed: seeds the geometry draws; the same seed gives the same episodes.
      **kwargs: any field of :class:`TaskParams` (``delta``, ``action_duration``, ``num_samples``,
        ``max_actions``, ``privileged``, ...) or :class:`ModelParams` (``grip_force``,
        ``hook_break_length``, ``hook_stiffness``, ...), with their documented defaults.

    Raises:
      ValueError: for an unknown name or keyword, or an invalid value (naming it).
    """
    if isinstance(name_or_geometry, str):
        if name_or_geometry not in DISTRIBUTIONS:
            raise ValueError(f"unknown environment {name_or_geometry!r}; choose one of {names()}")
        geometry = DISTRIBUTIONS[name_or_geometry]
    else:
        geometry = name_or_geometry
    task_params, model_params = split_params(**kwargs)
    return make_environment(geometry, task_params, model_params, seed=seed)


def split_params(**kwargs) -> tuple[TaskParams, ModelParams]:
    """``(TaskParams, ModelParams)`` from keyword overrides of either, as :func:`load` uses them.

    An unknown name raises ``ValueError`` listing the valid ones.
    """
    unknown = set(kwargs) - _TASK_FIELDS - _MODEL_FIELDS
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; task parameters: {sorted(_TASK_FIELDS)}, "
                         f"model parameters: {sorted(_MODEL_FIELDS)}")
    task_params = TaskParams(**{k: v for k, v in kwargs.items() if k in _TASK_FIELDS})
    model_params = ModelParams(**{k: v for k, v in kwargs.items() if k in _MODEL_FIELDS})
    return task_params, model_params
