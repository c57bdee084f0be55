# @package _global_
# The paper's audio reward (docs/audio.md): the training envs get the simulator's microphone and each
# primitive's reward is the hooks an AudioRewardEstimator hears in its sound (validation and
# evaluation keep the true count). reward.estimator: a saved estimator; null fits one on a GeomGreedy
# reference peel at the run's start and saves it as <run dir>/audio_estimator.json.
#   python -m velcro_rl.train reward=audio [reward.audio_noise=1.0] [reward.estimator=path.json]
reward:
  source: audio
  estimator: null
  audio_noise: null
  reference_seed: 12345
