# Weights & Biases, offline (no account needed; upload later: `wandb sync <run_dir>/wandb/offline-run-*`).
backend: wandb
offline: true
