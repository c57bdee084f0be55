"""Epsilon-greedy exploration around a Q policy, with a checkpointable schedule."""

from __future__ import annotations

import math
from typing import Any

from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import OneHot
from torchrl.modules import EGreedyModule

from velcro_rl.modules.config import ExplorationConfig


class EpsilonSchedule:
    """Drives the ``eps`` buffer of an :class:`~torchrl.modules.EGreedyModule`.

    Call :meth:`step` with the frames (decisions) and/or the episodes completed since the last call;
    ``"linear"`` follows frames, ``"exponential"`` (authors' schedule) follows episodes, ``"constant"``
    ignores both. The counters are in :meth:`state_dict`, so a resumed run continues the schedule.
    """

    def __init__(self, module: EGreedyModule, cfg: ExplorationConfig):
        self.module = module
        self.cfg = cfg
        self.frames = 0
        self.episodes = 0
        self._apply()

    @property
    def eps(self) -> float:
        """Current epsilon."""
        return self.value_at(self.frames, self.episodes)

    def value_at(self, frames: int, episodes: int) -> float:
        """Epsilon after ``frames`` frames and ``episodes`` episodes."""
        c = self.cfg
        if c.schedule == "linear":
            frac = min(1.0, frames / c.annealing_frames)
            return c.eps_init + frac * (c.eps_end - c.eps_init)
        if c.schedule == "exponential":
            return c.exp_floor + c.exp_scale * math.exp(-episodes / c.exp_episodes)
        return c.eps_init

    def step(self, frames: int = 0, episodes: int = 0) -> float:
        """Advance by ``frames`` frames and ``episodes`` finished episodes; returns the new epsilon."""
        if frames < 0 or episodes < 0:
            raise ValueError("EpsilonSchedule.step: counts must be non-negative")
        self.frames += int(frames)
        self.episodes += int(episodes)
        return self._apply()

    def _apply(self) -> float:
        eps = self.eps
        self.module.eps.data.fill_(eps)
        return eps

    def state_dict(self) -> dict[str, Any]:
        """Counters (and the epsilon they give) for checkpoints."""
        return {"frames": self.frames, "episodes": self.episodes, "eps": self.eps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore counters saved by :meth:`state_dict` and set the module's epsilon accordingly."""
        self.frames = int(state["frames"])
        self.episodes = int(state["episodes"])
        self._apply()


def build_exploration(
    policy: TensorDictModuleBase, cfg: ExplorationConfig | None = None
) -> tuple[TensorDictSequential, EpsilonSchedule]:
    """Wrap ``policy`` (which writes a one-hot ``"action"``) with epsilon-greedy exploration.

    Returns ``(exploration_policy, schedule)``: ``exploration_policy`` = ``TensorDictSequential(policy,
    EGreedyModule)``, to give to collectors (the wrapped policy still updates its recurrent state, only
    the action is replaced); ``schedule`` is an :class:`EpsilonSchedule` to step per frame/episode.
    Exploration is active under ``ExplorationType.RANDOM`` (collectors' default); evaluation under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` is greedy.
    """
    cfg = cfg or ExplorationConfig()
    greedy = EGreedyModule(
        spec=OneHot(cfg.action_dim),
        eps_init=1.0,
        eps_end=0.0,
        annealing_num_steps=1,
        action_key="action",
    )
    schedule = EpsilonSchedule(greedy, cfg)
    return TensorDictSequential(policy, greedy), schedule
