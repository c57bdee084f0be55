"""Episode videos: the rendered scene beside the fingertip force, one frame per primitive move.

:class:`EpisodeVideo` is a step observer of :class:`velcro_rl.envs.task.VelcroPeel`
(``task.add_observer(video)``): after the reset and after every primitive it renders the scene from a
named camera and keeps the move's tactile samples; when the episode ends it writes an MP4 (imageio
with its bundled ffmpeg). The right panel plots the net fingertip force ``|F1 + F2|`` of every tactile
sample so far, the current move highlighted, with the peeled fraction and the outcome.

:func:`recording_loader` wraps an environment loader so that the episodes with chosen seeds are
recorded; the evaluation app uses it for ``video=N`` (the first N episodes).

Needs a GL backend: ``MUJOCO_GL=egl`` on a headless machine (see ``velcro_rl/_gl_order.py``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from velcro_rl.envs import spec
from velcro_rl.envs.physics import render_backend_error

PLOT_COLOUR = "#d9711a"


class EpisodeVideo:
    """Record one episode to ``path`` (MP4).

    Args:
        path: output file; its folder is created.
        camera: camera name in the scene (``"overview"``) or id.
        width, height: size of the rendered scene; the force panel has the same size.
        fps: frames (primitive moves) per second of video.
        title: text above the force panel (e.g. the agent and the geometry).

    Attributes:
        frames: number of frames recorded so far.
        written: the path once the video was written, else None.
    """

    def __init__(self, path: str | os.PathLike, camera: str | int = "overview", width: int = 320, height: int = 240,
                 fps: int = 8, title: str = ""):
        if width < 16 or height < 16 or fps < 1:
            raise ValueError("EpisodeVideo: width and height must be >= 16 and fps >= 1")
        self.path = Path(path)
        self.camera = camera
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.title = title
        self._scenes: list[np.ndarray] = []
        self._forces: list[np.ndarray] = []
        self._peeled: list[float] = []
        self._outcome = spec.Outcome.RUNNING
        self.written: Path | None = None

    @property
    def frames(self) -> int:
        return len(self._scenes)

    def __call__(self, physics, task) -> None:
        """Step observer: one frame now; write the file when the episode is over."""
        if self.written is not None:
            return
        try:
            scene = physics.render(self.height, self.width, camera_id=self.camera)
        except Exception as err:  # noqa: BLE001 - re-raised with the fix
            raise render_backend_error("the episode video", err) from err
        self._scenes.append(np.asarray(scene))
        tactile = np.asarray(task.tactile, dtype=np.float64).reshape(-1, spec.TACTILE_CHANNELS)
        self._forces.append(np.linalg.norm(tactile[:, 0:3] + tactile[:, 6:9], axis=1))
        self._peeled.append(float(physics.peeled_fraction()))
        self._outcome = task.outcome
        if task.outcome != spec.Outcome.RUNNING:
            self.write()

    def write(self) -> Path:
        """Compose the frames with the force panel and write the MP4; returns its path."""
        import imageio.v2 as imageio

        if not self._scenes:
            raise RuntimeError("EpisodeVideo.write: no frame was recorded")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        panel = _ForcePanel(self.width, self.height, self.title)
        tmp = self.path.with_name(f".{self.path.stem}.tmp-{os.getpid()}{self.path.suffix}")
        with imageio.get_writer(tmp, fps=self.fps, codec="libx264", quality=7, macro_block_size=8) as writer:
            for i, scene in enumerate(self._scenes):
                last = i == len(self._scenes) - 1
                outcome = spec.Outcome(self._outcome).name.lower() if last else ""
                right = panel.draw(self._forces[: i + 1], self._peeled[i], i, outcome)
                writer.append_data(np.concatenate([scene[..., :3], right], axis=1))
        os.replace(tmp, self.path)
        self.written = self.path
        return self.path


class _ForcePanel:
    """A reusable matplotlib canvas drawing the force history as an RGB array of the scene's size."""

    def __init__(self, width: int, height: int, title: str):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.16, 0.17, 0.8, 0.68))
        self.ax.set_xlabel("tactile sample", fontsize=7)
        self.ax.set_ylabel("|F1 + F2| (N)", fontsize=7)
        self.ax.tick_params(labelsize=6)
        (self.history,) = self.ax.plot([], [], color="0.6", lw=0.8)
        (self.current,) = self.ax.plot([], [], color=PLOT_COLOUR, lw=1.4)
        self.text = self.fig.text(0.5, 0.93, "", ha="center", va="center", fontsize=7)
        self.title = title

    def draw(self, forces: list[np.ndarray], peeled: float, move: int, outcome: str) -> np.ndarray:
        values = np.concatenate(forces) if forces else np.zeros(1)
        x = np.arange(values.size)
        n_last = forces[-1].size if forces else 0
        self.history.set_data(x, values)
        self.current.set_data(x[values.size - n_last:], values[values.size - n_last:])
        self.ax.set_xlim(0, max(15, values.size))
        self.ax.set_ylim(0, max(10.0, 1.1 * float(values.max())))
        status = f"move {move}  peeled {100 * peeled:.0f} %" + (f"  {outcome}" if outcome else "")
        self.text.set_text(f"{self.title}\n{status}" if self.title else status)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


def _load_recorded(loader, videos: dict, camera, width, height, fps, geometry, seed=None, **kwargs):
    env = loader(geometry, seed, **kwargs) if seed is not None else loader(geometry, **kwargs)
    target = videos.get(seed)
    if target is not None:
        path, title = target
        env.task.add_observer(EpisodeVideo(path, camera=camera, width=width, height=height, fps=fps, title=title))
    return env


def recording_loader(loader, videos: dict, camera: str | int = "overview", width: int = 320, height: int = 240,
                     fps: int = 8):
    """``loader(geometry, seed, ...)`` that attaches an :class:`EpisodeVideo` to the envs of the given seeds.

    Args:
        loader: the environment loader to wrap (``loader(geometry, seed, **kwargs)``).
        videos: ``{seed: (path, title)}`` of the episodes to record.
    """
    return functools.partial(_load_recorded, loader, dict(videos), camera, int(width), int(height), int(fps))


__all__ = ["EpisodeVideo", "recording_loader"]
