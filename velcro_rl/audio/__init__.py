"""The paper's audio reward: hooks broken per action estimated from the sound of peeling.

``AudioRewardEstimator`` (``fit`` on a recording, ``fit_reference`` on one peel of a microphone env,
``estimate`` one action's hooks, ``save`` / ``load``); ``AudioRewardEnvironment`` (a dm_control env
whose reward is the estimate, for ``reward=audio`` training). The sound itself is the simulator's
(``velcro_rl.envs.load(..., microphone=True)``, ``velcro_rl.envs.microphone``). docs/audio.md.
"""

from velcro_rl.audio.estimator import FULL_STRIP_HOOKS, AudioRewardEstimator, check_recording
from velcro_rl.audio.reference import Peel, record_peel

__all__ = ["FULL_STRIP_HOOKS", "AudioRewardEstimator", "Peel", "check_recording", "record_peel"]
