# velcro-rl training application: `python -m velcro_rl.train [group=option ...] [key=value ...]`.
# Groups: env (case1 case2 case3 train), agent (multistep singlestep reactive), obs (full no_force
# no_position), logger (wandb csv tensorboard none), collector (local ray), reward (simulator audio: docs/audio.md),
# experiment (smoke paper); `tau=1|2|4|8` is the
# multi-step agent's maximum number of primitives per decision (a value: Hydra group names cannot be
# numbers; singlestep and reactive always use 1).
# Sweeps are plain multiruns, e.g. `python -m velcro_rl.train -m agent=multistep,singlestep obs=full,no_force`.
defaults:
  - train_schema
  - _self_
  - env: train
  - obs: full
  - agent: multistep
  - logger: wandb
  - collector: local
  - reward: simulator
  - experiment: null

tau: 8
env:
  tau: ${tau}
  # The run's seed seeds its environment's geometry stream too (before 2026-12-20 it did not: every
  # run drew env seed 0's geometries whatever its `seed`). `env.seed=<n>` still sets it apart.
  seed: ${seed}

# The default experiment: the paper's protocol (env=train: the full training distribution, = test case
# 3's; test on case1..case3), sized for a 60-minute budget on a 2-core CPU machine
# (train.max_minutes=60; a run alone on such a machine collects 1.26x faster with
# collector.num_collectors=2, scripts/touch_solo.sh). The paper's own setting is experiment=paper.
# Measured on case 2 (docs/results/learning.md): a smaller tactile encoder than the
# authors' 234 / 512 (its LSTM was most of the full agent's compute: 79 % of the no-force agent's
# decisions per minute instead of 43 %), lr 1e-4, 4-step targets inside each sampled slice and a
# target copy every 100 updates (with 1-step targets and a copy every 250, an hour's updates move a
# reward back ~40 decisions; a peel takes ~80). The TD loss is L2 (loss.loss, the DQNConfig default
# since 2026-12-21): Huber fitted a median of the targets and ignored the lost holds
# (docs/touch_experiments.md).
agent:
  qnet:
    tactile_lstm_hidden: 64
    tactile_hidden: 128
optim:
  lr: 1.0e-4
replay:
  capacity: 50000
  batch_size: 32
loss:
  hard_period: 100
  n_step: 4
exploration:
  exp_episodes: 150.0
train:
  # 18 gradient steps per 50-decision batch (was 6 before 2026-12-25): the learner was starved. On
  # env=train, side by side, seeds 0 and 1, 18 beat 6 by 16-27 points at 60 min (seed 0) and at 25 min
  # (seed 1, idle host), paired p <= 0.011 (docs/results/learning_efficiency.md).
  updates_per_batch: 18
  async_collection: true
checkpoint:
  every_frames: 0
  every_minutes: 10.0

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${agent.name}_${env.obs}_tau${env.tau}_${env.name}_s${seed}
  job:
    chdir: false
