"""Loaders with ``velcro_rl.envs.load``'s signature over the test environments, for the apps'
``env_factory=app_fakes:<name>`` override (the tests directory must be on ``PYTHONPATH``)."""

from __future__ import annotations

import fake_velcro


def fake_load(name_or_geometry=None, seed=None, **task_kwargs):
    """The fake velcro env: a registry name samples the strip's yaw from ``seed``; a ``Geometry``
    (or a float) fixes the yaw (``geometry.euler[2]``)."""
    yaw = None
    if isinstance(name_or_geometry, (int, float)) and not isinstance(name_or_geometry, bool):
        yaw = float(name_or_geometry)
    elif hasattr(name_or_geometry, "euler"):
        yaw = float(name_or_geometry.euler[2])
    return fake_velcro.load(yaw, seed=seed, **task_kwargs)
