"""One recorded peel of a microphone env: the reference an audio reward estimator is fitted on."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from dm_control.rl import control

from velcro_rl.baselines import GeomGreedy
from velcro_rl.envs import load, spec


@dataclasses.dataclass
class Peel:
    """A recorded episode: its sound and the true hooks broken in each action.

    Attributes:
      recording: [actions * samples per action] float64, the actions' sounds end to end.
      hooks: [actions] the simulator's reward of each action (hooks broken).
      sample_rate: the microphone's rate (Hz).
      outcome: how the episode ended (``spec.Outcome`` name).
      audio_noise: the microphone's room-noise level.
    """

    recording: np.ndarray
    hooks: np.ndarray
    sample_rate: int
    outcome: str
    audio_noise: float

    def summary(self) -> dict[str, Any]:
        """JSON-able facts of the peel (kept in a fitted estimator's ``info``)."""
        return {"reference_actions": int(self.hooks.size), "reference_hooks": float(self.hooks.sum()),
                "reference_outcome": self.outcome, "reference_audio_noise": self.audio_noise}


def microphone_env(env, default_privileged: bool, **kwargs) -> control.Environment:
    """``env`` if it is a ``control.Environment`` with a microphone, else ``load(env, microphone=True,
    privileged=default_privileged, **kwargs)`` (``kwargs`` may set ``privileged`` itself)."""
    if isinstance(env, control.Environment):
        if kwargs:
            raise ValueError(f"parameters {sorted(kwargs)} apply to a name or geometry, not to a built env")
        if getattr(env.task, "microphone", None) is None:
            raise ValueError("the reference env has no microphone: build it with load(..., microphone=True)")
        return env
    return load(env, **{"privileged": default_privileged, **kwargs, "microphone": True})


def record_peel(env, policy=None, seed: int | None = 0, **kwargs) -> Peel:
    """Runs one episode of a microphone env and returns its sound and true hooks per action.

    Args:
      env: a ``control.Environment`` with ``microphone=True``, or a name or geometry for
        :func:`velcro_rl.envs.load` (built with ``microphone=True`` and, for GeomGreedy, ``privileged=True``).
      policy: ``policy(timestep) -> action``; default :class:`~velcro_rl.baselines.GeomGreedy`
        (which needs the privileged boundary observations).
      seed: reseeds the env's task (geometry draws and sound) first; None keeps its state.
      **kwargs: task or model parameters when ``env`` is a name or geometry.
    """
    env = microphone_env(env, policy is None, **kwargs)
    if policy is None:
        if spec.BOUNDARY_POINT not in env.observation_spec():
            raise ValueError("the default reference policy (GeomGreedy) needs privileged=True in the reference env")
        policy = GeomGreedy()
    if seed is not None:
        env.task.reseed(seed)
    if hasattr(policy, "reset"):
        policy.reset()
    timestep = env.reset()
    sounds, hooks = [], []
    while not timestep.last():
        timestep = env.step(policy(timestep))
        sounds.append(np.asarray(timestep.observation[spec.AUDIO], dtype=np.float64))
        hooks.append(float(timestep.reward))
    mic = env.task.microphone
    return Peel(recording=np.concatenate(sounds), hooks=np.asarray(hooks), sample_rate=mic.sample_rate,
                outcome=spec.Outcome(env.task.outcome).name, audio_noise=mic.noise)
