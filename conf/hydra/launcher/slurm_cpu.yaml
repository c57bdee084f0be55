# Slurm preset: one training run per task, on CPUs (the project's collectors and updates are CPU-bound).
#   python -m velcro_rl.train -m hydra/launcher=slurm_cpu hydra.launcher.partition=<yours> agent=...,...
# Size it to the run: timeout_min above train.max_minutes plus the final evaluation (a few minutes);
# cpus_per_task = env.num_workers + 1 (the learner). On a timeout Slurm sends SIGTERM: the run writes a
# final checkpoint and exits 143; submit again with resume=<run dir> to go on.
defaults:
  - submitit_slurm
  - _self_

partition: null
timeout_min: 120
cpus_per_task: 4
gpus_per_node: null
tasks_per_node: 1
mem_gb: 16
