# Slurm preset: one training run per task with one GPU for the learner (device=cuda replay.device=cpu).
#   python -m velcro_rl.train -m hydra/launcher=slurm_gpu hydra.launcher.partition=<gpu partition> device=cuda ...
# The simulator stays on the CPUs: cpus_per_task = env.num_workers + 1.
defaults:
  - submitit_slurm
  - _self_

partition: null
timeout_min: 120
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
