# @package _global_
# The paper's setting (REFERENCE.md section 5): one policy trained on the full training distribution
# (= test case 3) for 1500 episodes with RMSProp lr 2e-5, batch normalisation in the Q trunk,
# replay of 800 episodes, batches of 128 slices of 4 decisions, gamma 0.96, the authors' exponential
# epsilon schedule; no wall-clock budget (the paper needed ~30 h).
#   python -m velcro_rl.train experiment=paper                         (Table I row "Multi-step DRQN")
#   python -m velcro_rl.train -m experiment=paper agent=multistep,singlestep obs=full,no_force,no_position
#   python -m velcro_rl.train -m experiment=paper tau=1,2,4,8          (Table II)
defaults:
  - override /env: train

agent:
  qnet:
    norm: batch
    tactile_lstm_hidden: 234  # the authors' encoder (the default experiment uses 64 / 128)
    tactile_hidden: 512
optim:
  name: rmsprop
  lr: 2.0e-5
loss:
  gamma: 0.96
  hard_period: 1000
  n_step: 1
exploration:
  schedule: exponential
  exp_floor: 0.05
  exp_scale: 0.949
  exp_episodes: 500.0
replay:
  capacity: 160000
  batch_size: 128
  slice_len: 4
train:
  total_frames: null
  total_episodes: 1500
  max_minutes: null
  updates_per_batch: 8
eval:
  every_frames: 20000
  episodes: 20
  envs: [case1, case2, case3]  # validation on each test case's distribution (not its test set)
checkpoint:
  every_frames: 10000
  every_minutes: 30.0
