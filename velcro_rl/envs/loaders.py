"""Picklable dm_control environment factories used by the training and evaluation apps.

A *loader* has the signature of :func:`velcro_rl.envs.load`:
``loader(name_or_geometry, seed=None, **task_kwargs) -> control.Environment``. The apps take it
from ``env_factory="module:function"`` in the config (tests point it at a fake environment) or use
the simulator's ``load``. These helpers adapt a loader to the factory shapes of
:func:`velcro_rl.envs.torchrl_env.make_env` (``factory(seed)``) and
:func:`~velcro_rl.envs.torchrl_env.make_eval_env` (``loader(geometry, seed)``); they are
module-level partials, so they pickle into worker processes.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Mapping
from typing import Any

Loader = Callable[..., Any]


def resolve_loader(path: str | None) -> Loader:
    """``"package.module:function"`` -> the function; ``None`` -> ``velcro_rl.envs.load``."""
    if not path:
        from velcro_rl import envs

        load = getattr(envs, "load", None)
        if load is None:
            raise RuntimeError("velcro_rl.envs.load is not available; set env_factory=module:function")
        return load
    module, sep, attr = path.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"env_factory must look like 'package.module:function', got {path!r}")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"env_factory {path!r} cannot be imported: {err}") from err
    if not callable(fn):
        raise ValueError(f"env_factory {path!r} is not callable")
    return fn


def _seeded(loader: Loader, name: Any, task_kwargs: Mapping[str, Any], seed: int | None):
    return loader(name, seed=seed, **dict(task_kwargs))


def _geometry(loader: Loader, task_kwargs: Mapping[str, Any], geometry: Any, seed: int | None):
    return loader(geometry, seed=seed, **dict(task_kwargs))


def train_factory(loader: Loader, name: Any, task_kwargs: Mapping[str, Any] | None = None):
    """``factory(seed)`` for ``make_env``: ``loader(name, seed=seed, **task_kwargs)``."""
    return functools.partial(_seeded, loader, name, dict(task_kwargs or {}))


def geometry_loader(loader: Loader, task_kwargs: Mapping[str, Any] | None = None):
    """``loader(geometry, seed)`` for ``make_eval_env``: ``loader(geometry, seed=seed, **task_kwargs)``."""
    return functools.partial(_geometry, loader, dict(task_kwargs or {}))
