"""Greedy validation of the learning Q-network on a fixed validation set of geometries.

The validation geometries of each environment are drawn from its distribution with the seeds
``eval.seed, eval.seed + 1, ...`` (never a test set), so every validation of a run, and of every run
with the same ``eval`` settings, sees the same strips. :class:`Validator` runs them through the same
evaluation pipeline as ``python -m velcro_rl.evaluate`` and returns the paper's summary per
environment; the optional video of the first episode switches itself off (with a warning) where
the machine cannot render.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from velcro_rl.evaluation.metrics import summarize
from velcro_rl.evaluation.rollouts import run_qnet_episodes

log = logging.getLogger("velcro_rl.train")


class Validator:
    """Validation episodes of a run (config ``eval``).

    Args:
        cfg: the ``eval`` config (:class:`~velcro_rl.training.config.ValidationConfig`).
        env_cfg: the training env's :class:`~velcro_rl.envs.torchrl_env.EnvConfig` (its pipeline is
            reused: macro-actions, stacking, the run's frozen normalisation).
        loader: the dm_control loader of the run.
        video_dir: where validation videos go (``eval.video``).
    """

    def __init__(self, cfg, env_cfg, loader, video_dir: Path):
        self.cfg = cfg
        self.env_cfg = env_cfg
        self.loader = loader
        self.video_dir = Path(video_dir)
        self.video_failed = False

    def envs(self) -> dict[str, Any]:
        """``{label: environment}``: ``eval.envs`` by name, default the training env (labelled
        ``geometry`` when it is a programmatic geometry rather than a name)."""
        if self.cfg.envs:
            return {str(e): str(e) for e in self.cfg.envs}
        name = self.env_cfg.name
        return {name if isinstance(name, str) else "geometry": name}

    def run(self, qnet, norm_state, frames: int, title: str) -> tuple[dict[str, dict], Path | None]:
        """``({label: summary}, video or None)``: every validation env's episodes at ``frames`` decisions;
        the first env's first episode is recorded when ``eval.video`` is on."""
        by_env, video = {}, None
        for i, (label, target) in enumerate(self.envs().items()):
            record = bool(self.cfg.video) and i == 0 and not self.video_failed
            path = self.video_dir / f"validation_{frames:012d}.mp4" if record else None
            by_env[label], recorded = self._episodes(qnet, norm_state, target, path, f"{title}  {frames} decisions")
            if recorded is not None and recorded.is_file():
                video = recorded
        return by_env, video

    def _episodes(self, qnet, norm_state, target, video: Path | None, title: str):
        geometries = [target] * int(self.cfg.episodes)
        try:
            results = run_qnet_episodes(qnet, self.env_cfg, geometries, norm_state, self.loader, seed=self.cfg.seed,
                                        videos={0: (video, title)} if video else None)
        except RuntimeError as err:
            if video is None or "cannot render" not in str(err):
                raise
            log.warning("validation videos switched off: %s", err)
            self.video_failed, video = True, None
            results = run_qnet_episodes(qnet, self.env_cfg, geometries, norm_state, self.loader, seed=self.cfg.seed)
        return summarize(results), video
