seed: 2
tau: 8
device: cpu
resume: null
resume_fallback: false
run_dir: null
exp_name: null
env_factory: null
env:
  name: case2
  seed: 2
  tau: 8
  stop_rule: force
  force_threshold: 15.0
  force_measure: net
  displacement_fraction: 0.7
  delta: null
  obs: no_force
  tactile_basis: fingers
  normalize: true
  norm_steps: 100
  num_workers: 1
  task_kwargs: {}
agent:
  name: multistep
  qnet:
    use_tactile: false
    use_position: true
    recurrent: true
    tactile_lstm_hidden: 64
    tactile_hidden: 128
    feature_dim: 150
    mlp_hidden:
    - 512
    - 128
    lstm_hidden: 128
    dueling: false
    norm: layer
    tactile_channels: 12
    position_dim: 6
    action_dim: 6
    symmetry: none
exploration:
  schedule: exponential
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 100000
  exp_floor: 0.05
  exp_scale: 0.949
  exp_episodes: 150.0
  action_dim: 6
  repeat_mu: 0.0
  repeat_max: 20
loss:
  gamma: 0.96
  double_dqn: true
  target_update: hard
  hard_period: 100
  soft_tau: 0.005
  burn_in: 0
  clipped_double_q: false
  loss: l2
  n_step: 4
  aux_boundary_weight: 0.0
replay:
  capacity: 50000
  slice_len: 4
  batch_size: 32
  prioritized: false
  alpha: 0.6
  beta: 0.4
  priority_eta: 0.9
  pad_short: true
  max_staged_steps: 10000
  device: cpu
  preallocate: true
demo:
  episodes: 0
  demonstrator: geom_greedy
  rows_per_update: 2
  margin: 1.0
  margin_weight: 1.0
  pretrain_updates: 0
  max_attempts_factor: 3.0
  successful_only: true
optim:
  name: rmsprop
  lr: 0.0001
  alpha: 0.95
  eps: 1.0e-05
  momentum: 0.0
  weight_decay: 0.0
  max_grad_norm: 10.0
train:
  total_frames: 10000000
  total_episodes: null
  max_minutes: 60.0
  frames_per_batch: 50
  init_random_frames: 0
  learning_starts: 500
  updates_per_batch: 6
  async_collection: true
  progress: false
  worker_timeout_s: 45.0
  worker_startup_timeout_s: 300.0
  skip_nonfinite: 100
collector:
  backend: local
  num_collectors: 2
  ray_address: null
  ray_num_cpus: null
  ray_memory_gb: 1.0
eval:
  every_frames: 5000
  episodes: 10
  seed: 900000
  at_end: true
  video: false
  envs: null
checkpoint:
  every_frames: 0
  every_minutes: 10.0
  keep: 2
  save_replay: true
logger:
  backend: csv
  project: velcro-rl
  offline: true
  entity: null
  group: null
  tags: []
