"""Trained agents as small, shipped folders: export one from a run, load one as a ready policy.

An agent folder holds one checkpoint without what only training needs (no replay, no optimiser, no
target network): the Q-network's weights, the resolved training config (its env pipeline and network
shape) and the frozen observation statistics, a few MB. It is a checkpoint like any other, so the
evaluation app reads it as it is::

    python -m velcro_rl.evaluate checkpoint=pretrained/multistep case=3

and in Python::

    from velcro_rl import pretrained

    agent = pretrained.load("multistep")          # pretrained/<name>/, or any agent folder or run
    results = agent.evaluate(test_set(2)[:10])    # greedy episodes, as the evaluation app runs them
    env, policy = agent.make_env(test_set(2)[:10]), agent.policy   # or step it yourself (TorchRL)

``export(run_or_checkpoint, dest)`` writes such a folder from a training run (its newest checkpoint,
or the best validated one: ``<run dir>/best``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from velcro_rl.envs.loaders import geometry_loader, resolve_loader
from velcro_rl.envs.torchrl_env import EnvConfig, make_eval_env
from velcro_rl.evaluation.metrics import EpisodeResult
from velcro_rl.evaluation.rollouts import run_qnet_episodes
from velcro_rl.modules import build_q_network
from velcro_rl.modules.config import QNetConfig
from velcro_rl.utils import checkpoint as ckpt_lib
from velcro_rl.utils.resources import data_dir
from velcro_rl.utils.structured import to_dataclass

AGENT_KEYS = ("format", "config", "qnet", "norm_state", "counters", "exp_name", "last_eval", "groups", "run_id")
"""What an agent folder keeps of a training checkpoint's state."""


@dataclasses.dataclass
class PretrainedAgent:
    """A trained Q-network with the env pipeline it was trained through.

    Attributes:
        qnet: the :class:`~velcro_rl.modules.QNetwork` (eval mode); ``qnet.policy`` acts greedily.
        env_cfg: the training env's :class:`~velcro_rl.envs.torchrl_env.EnvConfig` (macro-actions,
            stacking, observation set).
        norm_state: the frozen observation statistics of training.
        info: the agent's provenance: checkpoint path, agent, obs, tau, training env, counters.
    """

    qnet: Any
    env_cfg: EnvConfig
    norm_state: dict | None
    info: dict

    @property
    def policy(self):
        """The greedy policy (a TensorDict module: observations in, ``action`` out)."""
        return self.qnet.policy

    def make_env(self, geometries: Sequence[Any], seed: int = 0, env_factory: str | None = None):
        """A TorchRL env that plays ``geometries`` in order (episode ``j`` with env seed ``seed + j``)
        through the agent's own pipeline and statistics, with the policy's recurrent-state primer."""
        cfg = dataclasses.replace(self.env_cfg, seed=int(seed), num_workers=1)
        primer = self.qnet.make_primer()
        return make_eval_env(cfg, list(geometries), norm_state=self.norm_state,
                             policy_primers=[primer] if primer is not None else [],
                             geometry_loader=geometry_loader(resolve_loader(self._loader(env_factory)), cfg.task_kwargs))

    def evaluate(self, geometries: Sequence[Any], seed: int = 0, env_factory: str | None = None,
                 progress: bool = False) -> list[EpisodeResult]:
        """Greedy episodes on ``geometries``: the same episodes as ``python -m velcro_rl.evaluate``."""
        return run_qnet_episodes(self.qnet, self.env_cfg, list(geometries), self.norm_state,
                                 resolve_loader(self._loader(env_factory)), seed=seed, progress=progress)

    def _loader(self, env_factory: str | None) -> str | None:
        """``env_factory``, else the one the agent was trained through (its extra inputs come from it)."""
        return env_factory if env_factory is not None else self.info.get("env_factory")


def agent_folder(name_or_path: str | os.PathLike) -> Path:
    """``pretrained/<name>`` for a shipped agent's name, else the path itself (an agent folder, a
    training run or one checkpoint); ``FileNotFoundError`` naming what exists when neither does."""
    path = Path(name_or_path)
    if path.exists():
        return path
    shipped = data_dir("pretrained") / str(name_or_path)
    if shipped.exists():
        return shipped
    names = sorted(p.name for p in data_dir("pretrained").iterdir() if p.is_dir())
    raise FileNotFoundError(f"no agent {str(name_or_path)!r}: not a path, and the shipped agents are {names}")


def load(name_or_path: str | os.PathLike, device: str = "cpu") -> PretrainedAgent:
    """The agent in ``name_or_path`` (see :func:`agent_folder`), its Q-network rebuilt from the saved
    config and loaded; a corrupt or incomplete folder raises :class:`~velcro_rl.utils.checkpoint.CheckpointError`."""
    state, ckpt = ckpt_lib.load_checkpoint(agent_folder(name_or_path), map_location=device)
    cfg = state["config"]
    qnet = build_q_network(to_dataclass(QNetConfig, cfg["agent"]["qnet"])).to(device)
    qnet.load_state_dict(state["qnet"])
    qnet.eval()
    info = {"checkpoint": str(ckpt), "agent": cfg["agent"]["name"], "obs": cfg["env"]["obs"],
            "tau": cfg["env"]["tau"], "train_env": cfg["env"]["name"], "counters": state.get("counters"),
            "exp_name": state.get("exp_name"), "last_eval": state.get("last_eval"),
            "env_factory": cfg.get("env_factory")}
    return PretrainedAgent(qnet, to_dataclass(EnvConfig, cfg["env"]), state["norm_state"], info)


def export(source: str | os.PathLike, dest: str | os.PathLike) -> Path:
    """Write the agent of ``source`` (a run directory, ``<run dir>/best`` or one checkpoint) to the
    folder ``dest`` (:data:`AGENT_KEYS` of its newest checkpoint, atomically); returns its checkpoint."""
    state, _ = ckpt_lib.load_checkpoint(source)
    missing = [k for k in ("config", "qnet", "norm_state") if k not in state]
    if missing:
        raise ckpt_lib.CheckpointError(f"{source}: not a training checkpoint (no {missing})")
    kept = {k: state[k] for k in AGENT_KEYS if k in state}
    return ckpt_lib.save_checkpoint(dest, int(state["counters"]["frames"]), kept, keep=1)
