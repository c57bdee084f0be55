"""Gymnasium environments: the velcro task outside TorchRL.

Importing this module registers one Gymnasium environment per named environment of
:func:`velcro_rl.envs.names` (``case1``, ``case2``, ``case3``, ``train``)::

    import gymnasium as gym
    import velcro_rl.gym  # noqa: F401  (registers the ids)

    env = gym.make("velcro_rl/VelcroPeel-case1-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Each id maps to :class:`VelcroPeelEnv`, a thin adapter of the same dm_control environment that the
TorchRL pipeline wraps: one step is one primitive move (no macro-actions, no normalisation: add
Gymnasium wrappers as you need). Observations are a ``Dict`` of ``tactile`` (``[15, 12]`` float32: both
fingertips' force and torque, 30 Hz over the move) and ``position`` (``[6]``: gripper xyz and its
hinges' deviation from the grasp orientation, see ``velcro_rl.envs.spec.POSITION``); the action is
``Discrete(6)`` (``+x, -x, +y, -y, +z, -z``, 1.5 cm each); the reward is the number of hooks broken by
the move. ``terminated`` on success, a lost hold or a flagged divergence; ``truncated`` at the 200-move
limit. ``info`` carries ``outcome`` (``"running"``, ``"success"``, ``"lost_hold"``, ``"diverged"``,
``"time_limit"``), ``peeled`` (fraction) and ``geometry``. Keyword arguments of :func:`gymnasium.make`
other than ``render_mode``, ``width``, ``height`` and ``camera`` go to :func:`velcro_rl.envs.load`
(``delta``, ``max_actions``, ``grip_force``, ...).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from velcro_rl.envs import load, names, spec

NAMESPACE = "velcro_rl"
VERSION = 0


def env_id(name: str) -> str:
    """The Gymnasium id of the named environment, e.g. ``velcro_rl/VelcroPeel-case1-v0``."""
    return f"{NAMESPACE}/VelcroPeel-{name}-v{VERSION}"


class VelcroPeelEnv(gymnasium.Env):
    """A Gymnasium view of one named velcro environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, env_name: str = "case1", render_mode: str | None = None, width: int = 320,
                 height: int = 240, camera: str = "overview", **load_kwargs: Any):
        if env_name not in names():
            raise ValueError(f"unknown environment {env_name!r}; choose one of {names()}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.env_name, self.render_mode = env_name, render_mode
        self._width, self._height, self._camera = int(width), int(height), camera
        self._dm = load(env_name, **load_kwargs)
        obs_spec = self._dm.observation_spec()
        self.observation_space = spaces.Dict({
            key: spaces.Box(-np.inf, np.inf, shape=obs_spec[key].shape, dtype=np.float32)
            for key in (spec.TACTILE, spec.POSITION)
        })
        self.action_space = spaces.Discrete(spec.NUM_ACTIONS)
        self._done = True

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._dm.task.reseed(seed)  # the same seed gives the same geometry sequence
        timestep = self._dm.reset()
        self._done = False
        return self._observation(timestep), self._info(timestep)

    def step(self, action):
        if self._done:
            raise RuntimeError("VelcroPeelEnv.step called after the episode ended; call reset() first")
        if not self.action_space.contains(action):
            action_value = np.asarray(action)
            if action_value.shape != () or not self.action_space.contains(int(action_value)):
                raise ValueError(f"action must be an integer in [0, {spec.NUM_ACTIONS}), got {action!r}")
        timestep = self._dm.step(int(action))
        terminated = timestep.last() and timestep.discount == 0.0
        truncated = timestep.last() and not terminated
        self._done = timestep.last()
        return (self._observation(timestep), float(timestep.reward or 0.0), bool(terminated), bool(truncated),
                self._info(timestep))

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._dm.physics.render(self._height, self._width, camera_id=self._camera)

    def close(self):
        self._dm.close()

    # ------------------------------------------------------------------ helpers
    @property
    def dm_env(self):
        """The wrapped dm_control environment (physics, task)."""
        return self._dm

    @staticmethod
    def _observation(timestep) -> dict[str, np.ndarray]:
        return {key: np.asarray(timestep.observation[key], dtype=np.float32) for key in (spec.TACTILE, spec.POSITION)}

    def _info(self, timestep) -> dict[str, Any]:
        task = self._dm.task
        return {"outcome": spec.Outcome(task.outcome).name.lower(),
                "peeled": float(timestep.observation[spec.STATUS][spec.STATUS_PEELED]),
                "geometry": task.geometry}


def register_all() -> list[str]:
    """Register every named environment (idempotent); returns the ids."""
    ids = []
    for name in names():
        id_ = env_id(name)
        if id_ not in gymnasium.registry:
            gymnasium.register(id=id_, entry_point=f"{__name__}:VelcroPeelEnv", kwargs={"env_name": name},
                               max_episode_steps=None, disable_env_checker=False)
        ids.append(id_)
    return ids


IDS = register_all()

__all__ = ["VelcroPeelEnv", "env_id", "register_all", "IDS", "NAMESPACE"]
