"""Overrides for a one-iteration training run on the real simulator (shared by the option tests)."""

TINY_REAL = [
    "env=case2", "logger=none", "env.norm_steps=10", "train.total_frames=20", "train.frames_per_batch=10",
    "train.learning_starts=10", "train.updates_per_batch=1", "train.progress=false", "replay.batch_size=4",
    "eval.every_frames=0", "eval.episodes=1", "checkpoint.every_frames=0", "+env.task_kwargs.max_actions=6",
]
