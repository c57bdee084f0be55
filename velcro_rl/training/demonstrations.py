"""Demonstration episodes for the learner: a privileged scripted policy run in the agent's own env.

Why: on case 2 the learned agents settle on the blind lift within minutes and rarely leave it
(docs/results/learning.md), although the tactile signal suffices (tactile-greedy). A few
whole peels in the replay, as in DQfD (Hester et al., AAAI 2018) and R2D3 (Paine et al., 2019),
show the learner what a peel looks like from its own inputs. The demonstrator is GeomGreedy: it
reads the true peeling boundary from the simulator, which the learner never sees. Its episodes are
recorded through the agent's own TorchRL pipeline (macro-action repeat, observation ablation,
normalisation, recurrent-state primers), so a demonstration has exactly the entries and the action
semantics of the agent's own data: a no-force agent gets the same episodes without the tactile
entries, and must peel from what it sees.

:func:`collect_demonstrations` returns a :class:`DemonstrationSet`: the episodes padded to one
length, ``[N, T]``, with ``"valid"`` False on the padding (the replay's convention), each starting
at its reset (``is_init`` True at step 0), so the loss runs them from an exact zero state and needs
no stored state.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import dm_env
import torch
from tensordict import TensorDict, TensorDictBase

from velcro_rl.envs import spec as S
from velcro_rl.objectives.sequence_dqn import EXPERT
from velcro_rl.training.replay import VALID

DEMONSTRATORS = ("geom_greedy", "geom_greedy_one_step")
"""``geom_greedy``: GeomGreedy judging each move by where the env's macro-action repeat ends it
(``GeomGreedy(repeat=tau)``); ``geom_greedy_one_step``: judging it by one primitive, as before
2026-12-21 (in the tau-8 macro env it peeled 60 % of 20 case-2 draws against 95 %,
``studies/touch/demonstrator_macro.py``)."""
DEMO_SEED_OFFSET = 3_000_017
"""The demonstration env is seeded ``seed + DEMO_SEED_OFFSET``: its geometries are not the training env's."""


@dataclasses.dataclass
class DemoConfig:
    """Demonstrations in the replay (``demo.*`` of the training app; off by default, the paper has none).

    Attributes:
        episodes: successful demonstration episodes recorded at the start of the run (0 = off). They
            are recorded again, identically, when a run resumes (the simulator is deterministic per
            seed), so checkpoints do not carry them.
        demonstrator: the scripted policy (:data:`DEMONSTRATORS`); it reads the true boundary.
        rows_per_update: whole demonstration episodes added to every update, beside the agent's own
            ``replay.batch_size`` slices; their TD loss and the margin loss are added to the update's.
        margin: DQfD's large-margin loss, ``max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E)`` on
            demonstration decisions: the demonstrator's action must be worth ``margin`` more than any
            other (same units as the reward: hooks).
        margin_weight: weight of that loss (0 = demonstrations as plain replay, as in R2D3).
        pretrain_updates: updates on demonstrations alone before the first collection (DQfD's
            pre-training phase); they count in ``updates``.
        max_attempts_factor: recording gives up after ``factor * episodes`` attempts.
        successful_only: keep only the episodes the demonstrator peeled (in the agent's tau-8
            macro-action env, ``geom_greedy`` peeled 19 of 20 case-2 draws).
    """

    episodes: int = 0
    demonstrator: str = "geom_greedy"
    rows_per_update: int = 2
    margin: float = 1.0
    margin_weight: float = 1.0
    pretrain_updates: int = 0
    max_attempts_factor: float = 3.0
    successful_only: bool = True

    def __post_init__(self) -> None:
        if self.demonstrator not in DEMONSTRATORS:
            raise ValueError(f"demo.demonstrator must be one of {DEMONSTRATORS}, got {self.demonstrator!r}")
        if self.episodes < 0 or self.pretrain_updates < 0:
            raise ValueError("demo.episodes and demo.pretrain_updates must be >= 0")
        if self.episodes and self.rows_per_update < 1:
            raise ValueError("demo.rows_per_update must be >= 1 when demo.episodes > 0")
        if not (self.margin >= 0 and self.margin_weight >= 0 and self.max_attempts_factor >= 1):
            raise ValueError("demo.margin and demo.margin_weight must be >= 0, demo.max_attempts_factor >= 1")


class PrivilegedScriptPolicy:
    """A TorchRL policy that acts with a scripted ``dm_env`` policy on the raw simulator.

    The scripted policy (e.g. :class:`~velcro_rl.baselines.scripted.GeomGreedy`) reads the task's
    raw observation (privileged entries included) from the dm_control env inside ``env``, not the
    TorchRL entries, which may be normalised or ablated. It writes a one-hot ``"action"``.

    Args:
        env: a single (not batched) env from :func:`velcro_rl.envs.torchrl_env.make_env` whose task
            was loaded with ``privileged=True``.
        script: ``script(timestep) -> primitive index`` (with an optional ``reset()``).
    """

    def __init__(self, env, script: Callable[[dm_env.TimeStep], int]):
        self.dm_env = _dm_control_env(env)
        self.script = script

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        first = bool(td.get("is_init", torch.ones(1, dtype=torch.bool)).reshape(-1)[0])
        if first and hasattr(self.script, "reset"):
            self.script.reset()
        obs = self.dm_env.task.get_observation(self.dm_env.physics)
        step_type = dm_env.StepType.FIRST if first else dm_env.StepType.MID
        action = int(self.script(dm_env.TimeStep(step_type, None, None, obs)))
        onehot = torch.zeros(*td.batch_size, S.NUM_ACTIONS, dtype=torch.long)
        onehot[..., action] = 1
        td.set("action", onehot)
        return td


def _dm_control_env(env):
    base = getattr(env, "base_env", env)
    inner = getattr(base, "_env", None)
    if inner is None or not hasattr(inner, "physics") or not hasattr(inner, "task"):
        raise TypeError("PrivilegedScriptPolicy needs a single TorchRL env wrapping a dm_control env "
                        "(make_env with num_workers=1)")
    return inner


@dataclasses.dataclass
class DemonstrationSet:
    """Demonstration episodes padded to ``[N, T]`` (see the module docstring).

    Attributes:
        episodes: the data; ``"valid"`` ``[N, T]`` marks real decisions, ``"expert"`` ``[N, T, 1]``
            is True on them.
        success: per episode, whether the demonstrator peeled the strip.
        lengths: decisions per episode.
        attempts: episodes recorded in all, the discarded ones included.
    """

    episodes: TensorDict
    success: torch.Tensor
    lengths: torch.Tensor
    attempts: int = 0

    def __len__(self) -> int:
        return int(self.episodes.shape[0])

    @property
    def decisions(self) -> int:
        return int(self.lengths.sum())

    def sample(self, rows: int, generator: torch.Generator | None = None) -> TensorDict:
        """``rows`` whole episodes drawn uniformly with replacement, cut to their longest real length."""
        idx = torch.randint(len(self), (int(rows),), generator=generator)
        width = int(self.lengths[idx].max())
        return self.episodes[idx, :width]


def make_demonstrator(name: str, tau: int = 1):
    """The scripted demonstrator ``name`` (one of :data:`DEMONSTRATORS`) for an env whose decisions
    repeat a primitive up to ``tau`` times."""
    from velcro_rl.baselines.scripted import GeomGreedy

    if name == "geom_greedy":
        return GeomGreedy(repeat=int(tau))
    if name == "geom_greedy_one_step":
        return GeomGreedy()
    raise ValueError(f"unknown demonstrator {name!r}; choose from {DEMONSTRATORS}")


def collect_demonstrations(
    env,
    episodes: int,
    demonstrator: str = "geom_greedy",
    seed: int = 0,
    successful_only: bool = True,
    max_attempts: int | None = None,
    progress: bool = False,
) -> DemonstrationSet:
    """Record ``episodes`` demonstrations in ``env`` (a single, privileged TorchRL env; it is reset).

    With ``successful_only`` an episode the demonstrator did not peel (a lost hold or the time limit)
    is discarded and another one recorded, up to ``max_attempts`` (default ``2 * episodes``) in all;
    fewer kept than asked raises ``RuntimeError`` (the demonstrator does not work on this env).
    The demonstrator plans for the env's macro-action repeat limit (its ``MacroActionTransform``'s
    ``tau``; 1 without one).
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    attempts = int(max_attempts) if max_attempts is not None else 2 * int(episodes)
    env.set_seed(int(seed))
    policy = PrivilegedScriptPolicy(env, make_demonstrator(demonstrator, _macro_tau(env)))
    kept, success = [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(episodes), desc=f"demonstrations ({demonstrator})", unit="ep")
    tried = 0
    while len(kept) < int(episodes) and tried < attempts:
        tried += 1
        td = env.rollout(10_000, policy, break_when_any_done=True, auto_reset=True)
        ok = bool(td.get(("next", "status"))[-1, S.STATUS_SUCCESS] > 0.5)
        if successful_only and not ok:
            continue
        kept.append(td)
        success.append(ok)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if len(kept) < int(episodes):
        raise RuntimeError(f"{demonstrator} peeled only {len(kept)} of {tried} demonstration episodes "
                           f"(wanted {episodes}); does it work on this env?")
    return _pad(kept, torch.tensor(success), tried)


def _macro_tau(env) -> int:
    """The repeat limit of ``env``'s macro-action transform (1 if it has none)."""
    from velcro_rl.envs.torchrl_env import find_transform
    from velcro_rl.envs.transforms import MacroActionTransform

    macro = find_transform(env, MacroActionTransform)
    return 1 if macro is None else int(macro.tau)


def _pad(rollouts: list[TensorDictBase], success: torch.Tensor, attempts: int) -> DemonstrationSet:
    lengths = torch.tensor([int(td.shape[0]) for td in rollouts])
    width = int(lengths.max())
    rows = []
    for td in rollouts:
        n = int(td.shape[0])
        pad = torch.zeros(width - n, dtype=torch.long)
        row = torch.cat([td, td[pad].apply(torch.zeros_like)], 0) if n < width else td
        valid = torch.arange(width) < n
        row.set(VALID, valid)
        row.set(EXPERT, valid.unsqueeze(-1).clone())
        rows.append(row)
    return DemonstrationSet(torch.stack(rows, 0).contiguous(), success, lengths, int(attempts))


def demonstration_summary(demos: DemonstrationSet) -> dict[str, Any]:
    """Counts for the run's events and logs."""
    return {"episodes": len(demos), "attempts": demos.attempts, "decisions": demos.decisions,
            "mean_decisions": float(demos.lengths.float().mean()),
            "success": float(demos.success.float().mean())}


__all__ = ["DEMONSTRATORS", "DEMO_SEED_OFFSET", "EXPERT", "DemoConfig", "DemonstrationSet", "PrivilegedScriptPolicy", "collect_demonstrations",
           "demonstration_summary", "make_demonstrator"]


def record_run_demonstrations(demo_cfg: DemoConfig, env_cfg, loader, primers, norm_state, progress: bool = False):
    """``(demonstrations, summary, seconds)`` of a training run (``demo.*``): recorded through the
    agent's own env pipeline (``env_cfg``, ``primers``, the run's frozen ``norm_state``) on geometries of
    their own (``DEMO_SEED_OFFSET`` past the env's seed), with the privileged boundary the demonstrator
    reads. The same on every (re)start of a run: the seed does not depend on the restart count."""
    from velcro_rl.envs.loaders import train_factory
    from velcro_rl.envs.torchrl_env import make_env

    kwargs = {**env_cfg.task_kwargs, "privileged": True}
    demo_env_cfg = dataclasses.replace(env_cfg, seed=env_cfg.seed + DEMO_SEED_OFFSET, task_kwargs=kwargs,
                                       num_workers=1)
    t0 = time.monotonic()
    env = make_env(demo_env_cfg, policy_primers=primers, norm_state=norm_state,
                   dm_env_factory=train_factory(loader, env_cfg.name, kwargs))
    try:
        demos = collect_demonstrations(env, demo_cfg.episodes, demo_cfg.demonstrator, seed=demo_env_cfg.seed,
                                       successful_only=demo_cfg.successful_only,
                                       max_attempts=int(demo_cfg.max_attempts_factor * demo_cfg.episodes),
                                       progress=progress)
    finally:
        env.close()
    return demos, demonstration_summary(demos), time.monotonic() - t0
