# Local parallel sweeps (joblib): as many jobs at once as there are cores, each with one thread.
#   python -m velcro_rl.train -m hydra/launcher=local_parallel experiment=smoke agent=reactive,singlestep
# Same as hydra/launcher=joblib (n_jobs=-1: every core), with the loky backend's worker processes
# kept single-threaded; set hydra.launcher.n_jobs=N to leave cores free.
defaults:
  - joblib
  - _self_

n_jobs: -1
backend: loky
