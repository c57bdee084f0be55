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

The defaults (:func:`default_callbacks`) are the progress bar, periodic validation, the best
validated checkpoint and periodic checkpoints; pass ``callbacks=[*default_callbacks(cfg), MyCallback()]``
to add one.
"""

from __future__ import annotations

import time
from pathlib import Path

from velcro_rl.utils import checkpoint as ckpt_lib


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


class KeepBest(Callback):
    """Keep the best validated policy beside the last: after each validation whose score beats every
    earlier one, a checkpoint in ``<run_dir>/best`` (the full state but the replay; evaluate it with
    ``python -m velcro_rl.evaluate checkpoint=<run_dir>/best``). The score is the mean success over the
    validation envs, ties broken by the mean return; a resumed run starts from the saved best score."""

    def __init__(self):
        self.best: tuple[float, float] | None = None
        self.seen_frames: int | None = None

    @staticmethod
    def folder(run_dir: str | Path) -> Path:
        """Where a run's best checkpoint lives."""
        return Path(run_dir) / "best"

    def on_train_start(self, trainer) -> None:
        self.seen_frames = trainer.counters["last_eval_frames"] if trainer.last_eval is not None else None
        if ckpt_lib.latest_checkpoint(self.folder(trainer.run_dir)) is not None:
            state, _ = ckpt_lib.load_checkpoint(self.folder(trainer.run_dir))
            self.best = tuple(state["best_score"])

    def on_step_end(self, trainer) -> None:
        self._consider(trainer)

    def on_train_end(self, trainer, interrupted: bool) -> None:
        self._consider(trainer)

    def _consider(self, trainer) -> None:
        ev, frames = trainer.last_eval, trainer.counters["last_eval_frames"]
        if ev is None or frames == self.seen_frames:
            return
        self.seen_frames = frames
        envs = list((ev.get("envs") or {ev["env"]: ev}).values())
        score = (sum(s["eta"] for s in envs) / len(envs), sum(s["G"] for s in envs) / len(envs))
        if self.best is not None and score <= self.best:
            return
        self.best = score
        path = ckpt_lib.save_checkpoint(self.folder(trainer.run_dir), frames,
                                        {**trainer.state_dict(), "best_score": list(score)}, keep=1)
        trainer.events.write("best", path=str(path), frames=frames, eta=score[0], G=score[1])


def default_callbacks(cfg) -> list[Callback]:
    """The run's standard extensions: the progress bar (``train.progress``), validation, the best
    validated checkpoint (``checkpoint.keep_best``), periodic checkpoints."""
    return [*([ProgressBar()] if cfg.train.progress else []), PeriodicValidation(),
            *([KeepBest()] if cfg.checkpoint.keep_best else []), PeriodicCheckpoint()]
