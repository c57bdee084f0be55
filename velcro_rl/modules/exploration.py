"""Epsilon-greedy exploration around a Q policy (plain, or temporally extended), with a checkpointable schedule."""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import OneHot
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule

from velcro_rl.modules.config import ExplorationConfig


class EpsilonSchedule:
    """Drives the ``eps`` buffer of an :class:`~torchrl.modules.EGreedyModule`.

    Call :meth:`step` with the frames (decisions) and/or the episodes completed since the last call;
    ``"linear"`` follows frames, ``"exponential"`` (authors' schedule) follows episodes, ``"constant"``
    ignores both. The counters are in :meth:`state_dict`, so a resumed run continues the schedule.
    """

    def __init__(self, module: EGreedyModule | TemporallyExtendedEGreedy, cfg: ExplorationConfig):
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


class TemporallyExtendedEGreedy(TensorDictModuleBase):
    """Epsilon-z-greedy (Dabney, Ostrovski and Barreto, ICLR 2021): a random primitive, held for a while.

    At a decision that is not already repeating, with probability ``eps`` a uniformly random primitive
    is drawn together with a duration ``n`` from a zeta distribution truncated at ``max_repeat``
    (``P(n) ~ n^-mu``); that primitive replaces the greedy one for the next ``n`` decisions of this env.
    A reset (``is_init``) ends a repetition. Why here: a straight pull in one direction for several
    decisions is what peels a strip (or shows that it does not); one-decision random moves between
    greedy lifts never form one.

    In keys: ``"action"`` (one-hot, from the greedy policy), ``"is_init"``. Out key: ``"action"``.
    ``eps`` is a buffer, driven by :class:`EpsilonSchedule` like :class:`~torchrl.modules.EGreedyModule`'s.
    The per-env repetition (primitive and decisions left) lives in plain attributes of the process that
    collects: it is neither sent with the weights nor checkpointed, so a resumed run starts without a
    repetition in progress. Active only under ``ExplorationType.RANDOM`` (or unset), like ``EGreedyModule``.

    Args:
        action_dim: number of primitives.
        mu: the zeta exponent (the paper's 2: a mean duration of a few decisions, with long pulls
            now and then).
        max_repeat: the longest repetition, in decisions.
    """

    def __init__(self, action_dim: int, mu: float = 2.0, max_repeat: int = 20,
                 action_key: str = "action", is_init_key: str = "is_init"):
        super().__init__()
        if action_dim < 1 or max_repeat < 1 or not mu > 0:
            raise ValueError("TemporallyExtendedEGreedy: action_dim and max_repeat must be >= 1 and mu > 0")
        self.action_dim, self.action_key, self.is_init_key = int(action_dim), action_key, is_init_key
        self.in_keys, self.out_keys = [action_key, is_init_key], [action_key]
        self.register_buffer("eps", torch.tensor(1.0))
        weights = torch.arange(1, int(max_repeat) + 1, dtype=torch.float64) ** (-float(mu))
        self._durations = (weights / weights.sum()).float()
        self._held: torch.Tensor | None = None  # [N] primitive index per env
        self._left: torch.Tensor | None = None  # [N] decisions of the repetition still to come

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # noqa: D102
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)
        flat = action.reshape(-1, self.action_dim)
        n = flat.shape[0]
        if self._left is None or self._left.shape[0] != n:
            self._held = torch.zeros(n, dtype=torch.long)
            self._left = torch.zeros(n, dtype=torch.long)
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is not None:
            self._left = torch.where(is_init.reshape(n).bool(), torch.zeros_like(self._left), self._left)
        repeating = self._left > 0
        start = ~repeating & (torch.rand(n) < self.eps.cpu())
        if bool(start.any()):
            k = int(start.sum())
            self._held[start] = torch.randint(0, self.action_dim, (k,))
            self._left[start] = torch.multinomial(self._durations, k, replacement=True) + 1
        explore = repeating | start
        self._left = torch.where(explore, self._left - 1, self._left)
        random = torch.nn.functional.one_hot(self._held, self.action_dim).to(flat.dtype).to(flat.device)
        chosen = torch.where(explore.to(flat.device).unsqueeze(-1), random, flat)
        tensordict.set(self.action_key, chosen.reshape(action.shape))
        return tensordict


def build_exploration(
    policy: TensorDictModuleBase, cfg: ExplorationConfig | None = None
) -> tuple[TensorDictSequential, EpsilonSchedule]:
    """Wrap ``policy`` (which writes a one-hot ``"action"``) with epsilon-greedy exploration
    (temporally extended, :class:`TemporallyExtendedEGreedy`, when ``cfg.repeat_mu > 0``).

    Returns ``(exploration_policy, schedule)``: ``exploration_policy`` = ``TensorDictSequential(policy,
    EGreedyModule)``, to give to collectors (the wrapped policy still updates its recurrent state, only
    the action is replaced); ``schedule`` is an :class:`EpsilonSchedule` to step per frame/episode.
    Exploration is active under ``ExplorationType.RANDOM`` (collectors' default); evaluation under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` is greedy.
    """
    cfg = cfg or ExplorationConfig()
    if cfg.repeat_mu > 0:
        greedy = TemporallyExtendedEGreedy(cfg.action_dim, mu=cfg.repeat_mu, max_repeat=cfg.repeat_max)
    else:
        greedy = EGreedyModule(
            spec=OneHot(cfg.action_dim),
            eps_init=1.0,
            eps_end=0.0,
            annealing_num_steps=1,
            action_key="action",
        )
    schedule = EpsilonSchedule(greedy, cfg)
    return TensorDictSequential(policy, greedy), schedule
