"""Dataclass configs from OmegaConf nodes: the one conversion every stage's config goes through."""

from __future__ import annotations

import dataclasses
from typing import Any

from omegaconf import DictConfig, OmegaConf


def to_dataclass(cls: type, node: Any) -> Any:
    """Instantiate dataclass ``cls`` from a (Dict)Config node, recursively (runs ``__post_init__``)."""
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        return node
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    node = dict(node or {})
    kwargs = {}
    hints = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in node.items():
        if key not in hints:
            raise ValueError(f"{cls.__name__} has no field {key!r}")
        sub = _dataclass_type(cls, key)
        kwargs[key] = to_dataclass(sub, value) if sub is not None and isinstance(value, dict) else value
    return cls(**kwargs)


def _dataclass_type(cls: type, name: str) -> type | None:
    import typing

    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001
        return None
    hint = hints.get(name)
    for candidate in (hint, *getattr(hint, "__args__", ())):
        if isinstance(candidate, type) and dataclasses.is_dataclass(candidate):
            return candidate
    return None
