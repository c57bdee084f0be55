"""The training loop's extensions, as named hooks (BenchMARL's callbacks, TorchRL's trainer hooks).

:class:`~velcro_rl.training.trainer.Trainer` runs collect -> ingest -> learn -> log and calls, in the
order of its ``callbacks`` list:

- ``on_train_start(trainer)`` once, before the first batch;
- ``on_batch_logged(trainer, metrics)`` after each iteration's metrics are logged;
- ``on_step_end(trainer)`` when the iteration ends and no stop was requested (validation runs here:
  its time counts in the training clock, and a budget reached by it ends the run);
- ``on_before_next_batch(trainer)`` when the loop goes on to another batch (periodic checkpoints: the
  final one is the trainer's own);
- ``on_train_end(trainer, interrupted)`` once, after the loop and before the final checkpoint.

The defaults (:func:`default_callbacks`) are the progress bar, periodic validation and periodic
checkpoints; pass ``callbacks=[*default_callbacks(cfg), MyCallback()]`` to add one.
"""

from __future__ import annotations

import time


class Callback:
    """Base class: every hook is a no-op; override the ones you need."""

    def on_train_start(self, trainer) -> None:
        """Before the first batch (after the trainer is built)."""

    def on_batch_logged(self, trainer, metrics: dict[str, float]) -> None:
        """After an iteration's ``metrics`` were logged."""

    def on_step_end(self, trainer) -> None:
        """At the end of an iteration that was not asked to stop."""

    def on_before_next_batch(self, trainer) -> None:
        """When the loop goes on to collect another batch."""

    def on_train_end(self, trainer, interrupted: bool) -> None:
        """After the loop, before the final checkpoint; ``interrupted`` by a signal or a failure."""


class ProgressBar(Callback):
    """A tqdm bar over collected decisions (``train.progress``) with epsilon, episodes, loss, validation."""

    def __init__(self):
        self.bar = None

    def on_train_start(self, trainer) -> None:
        from tqdm.auto import tqdm

        total = trainer.cfg.train.total_frames
        self.bar = tqdm(total=total, initial=trainer.counters["frames"], desc=trainer.exp_name, unit="dec",
                        dynamic_ncols=True)
        self._last = trainer.counters["frames"]

    def on_batch_logged(self, trainer, metrics: dict[str, float]) -> None:
        frames = trainer.counters["frames"]
        self.bar.update(frames - self._last)
        self._last = frames
        post = {"eps": f"{metrics['train/epsilon']:.3f}", "ep": trainer.counters["episodes"]}
        if "train/loss" in metrics:
            post["loss"] = f"{metrics['train/loss']:.3g}"
        if trainer.last_eval is not None:
            post["val_eta"] = f"{trainer.last_eval['eta']:.2f}"
        self.bar.set_postfix(post)

    def on_train_end(self, trainer, interrupted: bool) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class PeriodicValidation(Callback):
    """Validate every ``eval.every_frames`` decisions, and once more at the end (``eval.at_end``) unless
    the run was interrupted or has just validated."""

    def on_step_end(self, trainer) -> None:
        v, n = trainer.cfg.eval, trainer.counters
        if int(v.every_frames) > 0 and int(v.episodes) > 0 and n["frames"] - n["last_eval_frames"] >= int(v.every_frames):
            trainer.validate()

    def on_train_end(self, trainer, interrupted: bool) -> None:
        v, n = trainer.cfg.eval, trainer.counters
        if not interrupted and v.at_end and int(v.episodes) > 0 and n["last_eval_frames"] != n["frames"]:
            trainer.validate()


class PeriodicCheckpoint(Callback):
    """Checkpoint every ``checkpoint.every_frames`` decisions or ``checkpoint.every_minutes`` of wall time
    since the last checkpoint (of any kind) or the start of this process's run."""

    def on_before_next_batch(self, trainer) -> None:
        c, n = trainer.cfg.checkpoint, trainer.counters
        due = int(c.every_frames) > 0 and n["frames"] - n["last_ckpt_frames"] >= int(c.every_frames)
        minutes = (time.monotonic() - trainer.last_checkpoint_time) / 60.0
        if due or (c.every_minutes is not None and minutes >= float(c.every_minutes)):
            trainer.save()


def default_callbacks(cfg) -> list[Callback]:
    """The run's standard extensions: the progress bar (``train.progress``), validation, checkpoints."""
    return [*([ProgressBar()] if cfg.train.progress else []), PeriodicValidation(), PeriodicCheckpoint()]
