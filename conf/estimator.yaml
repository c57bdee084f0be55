# Boundary-estimator application (the tactile-greedy baseline's estimator):
# `python -m velcro_rl.baselines.train_estimator kind=tactile [data.episodes=1000] [fit.epochs=40]`.
defaults:
  - estimator_schema
  - _self_

hydra:
  run:
    dir: outputs/estimator/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/estimator/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${kind}
  job:
    chdir: false
