"""What a run's config is, and what a resumed run may change of it.

A run's config is the typed :class:`~velcro_rl.training.config.TrainConfig` schema with the YAML tree and
the command line merged on top (:func:`schema_config`). A resumed run keeps its saved config; the new
command line may change leaf values (``train.max_minutes=120``) but not the config-group selections
nor the network's shape (:func:`apply_leaf_overrides`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import yaml
from omegaconf import DictConfig, OmegaConf

from velcro_rl.training.config import TrainConfig

log = logging.getLogger("velcro_rl.train")

GROUPS = ("env", "agent", "obs", "tau", "logger", "collector", "experiment", "reward")
"""Config groups (their selection cannot change on resume)."""


def schema_config(cfg: DictConfig | dict | TrainConfig) -> DictConfig:
    """``cfg`` merged onto the typed :class:`TrainConfig` schema (wrong keys/types raise)."""
    base = OmegaConf.structured(TrainConfig)
    if isinstance(cfg, TrainConfig):
        return OmegaConf.merge(base, OmegaConf.structured(cfg))
    return OmegaConf.merge(base, cfg)


def group_selections(cfg: DictConfig, choices: dict | None = None) -> dict[str, Any]:
    """The config-group selections of a run: Hydra's ``choices`` where known, else read off ``cfg``.

    ``experiment`` cannot be read off a composed config: it is None unless Hydra recorded it.
    """
    derived = {"env": cfg.env.name if isinstance(cfg.env.name, str) else None, "agent": cfg.agent.name,
               "obs": cfg.env.obs, "tau": cfg.tau, "logger": cfg.logger.backend,
               "collector": cfg.collector.backend, "experiment": None, "reward": cfg.reward.source}
    for key, value in (choices or {}).items():
        if key in derived and key != "tau" and value is not None:
            derived[key] = value
    return derived


def apply_leaf_overrides(cfg: DictConfig, overrides: Sequence[str], saved_groups: dict | None = None) -> DictConfig:
    """Apply a resumed run's command line to its saved config.

    Leaf overrides (``train.max_minutes=120``) change the saved value. Group selections (``env=``,
    ``agent=``, ``obs=``, ``logger=``, ``experiment=``, ``tau=``) may be repeated from the original command
    line: one equal to the run's own selection (``saved_groups``, default: read off ``cfg``) passes, a
    different one raises ``ValueError`` naming the group and both values. So does a changed
    ``agent.qnet.*`` value: the checkpoint's weights fix the network.
    """
    known = group_selections(cfg) if saved_groups is None else {**group_selections(cfg), **saved_groups}
    cfg = cfg.copy()
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.lstrip("+~")
        if not sep or key in ("resume", "hydra") or key.startswith("hydra."):
            continue
        if key in GROUPS:
            requested, saved = _parse_value(value), known.get(key)
            if saved is None and key == "experiment":
                log.warning("the checkpoint does not record its experiment selection: assuming %s=%s", key, value)
                continue
            if str(requested) != str(saved):
                raise ValueError(
                    f"cannot change the config group {key!r} when resuming: the run was started with "
                    f"{key}={saved}, the command line asks for {key}={value}. Resume keeps the run's own "
                    "selections (repeat them or leave them out); only leaf values such as "
                    "train.max_minutes can change"
                )
            continue
        new_value = OmegaConf.create({"v": _parse_value(value)})["v"]
        if key.startswith("agent.qnet.") and OmegaConf.select(cfg, key) != new_value:
            # the saved weights fix the network: a different shape could not load them
            raise ValueError(
                f"cannot change {key} when resuming: the run's network was built with "
                f"{key}={OmegaConf.select(cfg, key)} and its checkpoint holds those weights; start a new run instead"
            )
        OmegaConf.update(cfg, key, new_value, merge=False)
    return schema_config(cfg)


def _parse_value(text: str) -> Any:

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text
