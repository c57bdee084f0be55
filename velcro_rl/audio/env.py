"""``AudioRewardEnvironment``: the simulator with each primitive's reward estimated from its sound.

A ``dm_control`` ``control.Environment`` (what TorchRL's ``DMControlWrapper`` takes) over a microphone
env's physics and task: after each primitive it replaces the reward (the simulator's count of hooks
broken) by the estimator's estimate from the primitive's ``audio``, and drops ``audio`` from the
observations (the replay does not store sound). The macro-action transform then sums the estimated
rewards of a decision's primitives, as it sums the true ones. The true reward of the last step stays
readable as :attr:`AudioRewardEnvironment.true_reward`.
"""

from __future__ import annotations

import collections

import dm_env
from dm_control.rl import control

from velcro_rl.audio.estimator import AudioRewardEstimator
from velcro_rl.envs import spec


class AudioRewardEnvironment(control.Environment):
    """``env``'s physics and task, with the reward estimated from the sound by ``estimator``.

    Args:
      env: a ``control.Environment`` built with ``microphone=True`` (``velcro_rl.envs.load``).
      estimator: a fitted :class:`~velcro_rl.audio.AudioRewardEstimator` for the env's microphone
        (same sample rate and action length).

    Raises:
      ValueError: ``env`` has no microphone, or the estimator was made for another rate or length.
    """

    def __init__(self, env: control.Environment, estimator: AudioRewardEstimator):
        mic = getattr(env.task, "microphone", None)
        if mic is None:
            raise ValueError("AudioRewardEnvironment needs an env with a microphone: load(..., microphone=True)")
        if not estimator.fitted:
            raise ValueError("AudioRewardEnvironment needs a fitted estimator (fit, fit_reference or load)")
        if mic.sample_rate != estimator.sample_rate or mic.num_samples != estimator.action_samples:
            raise ValueError(f"the env's microphone records {mic.num_samples} samples per action at {mic.sample_rate} "
                             f"Hz; the estimator was made for {estimator.action_samples} at {estimator.sample_rate} Hz")
        super().__init__(env.physics, env.task, n_sub_steps=env.task.params.steps_per_action)
        self.estimator = estimator
        self.true_reward: float | None = None
        """The simulator's reward (hooks broken) of the last step; None after a reset."""

    def _without_audio(self, observation):
        observation = collections.OrderedDict(observation)
        observation.pop(spec.AUDIO, None)
        return observation

    def reset(self) -> dm_env.TimeStep:
        timestep = super().reset()
        self.true_reward = None
        return timestep._replace(observation=self._without_audio(timestep.observation))

    def step(self, action) -> dm_env.TimeStep:
        timestep = super().step(action)
        if timestep.first():  # the step after the last one resets (this class's reset: no audio)
            return timestep
        observation = collections.OrderedDict(timestep.observation)
        audio = observation.pop(spec.AUDIO)
        self.true_reward = None if timestep.reward is None else float(timestep.reward)
        return timestep._replace(reward=self.estimator.estimate(audio), observation=observation)

    def observation_spec(self):
        return self._without_audio(super().observation_spec())
