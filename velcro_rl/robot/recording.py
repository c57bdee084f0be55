"""Recorded episodes: :class:`RecordingDriver` writes what a driver measured, :class:`ReplayDriver` plays it back.

A lab wraps its driver in a ``RecordingDriver`` while the robot runs; every move is saved as it ends (one
``.npz`` per episode, rewritten after each move, so a crash loses nothing). Offline, ``ReplayDriver``
feeds a recording to :class:`~velcro_rl.robot.RobotEnv`: the same moves give back the same wrenches,
poses and rewards, so the observations an agent saw on the robot, the pipeline's transforms and a new
agent's first decisions can be checked without the arm. A policy that asks for another move than the
one recorded gets a :class:`~velcro_rl.robot.ReplayMismatchError` naming the move.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from velcro_rl.envs import spec
from velcro_rl.robot.driver import MoveResult, ReplayMismatchError, RobotDriver

FORMAT_VERSION = 1
_ARRAYS = ("start_pose", "displacements", "durations", "wrenches", "timestamps", "rewards", "holding", "success",
           "diverged", "poses", "peeled")


@dataclasses.dataclass
class EpisodeRecording:
    """One episode as a driver measured it (``A`` moves of ``n`` samples).

    Attributes:
        start_pose: ``[6]`` the pose at the episode's start.
        heading: the palm's heading at the grasp (rad; NaN where the driver does not report it).
        start_peeled: the peeled fraction at the start (NaN if unknown).
        displacements ``[A, 3]``, durations ``[A]``: the commanded moves.
        wrenches ``[A, n, 12]``, timestamps ``[A, n]``, rewards ``[A]``, holding / success / diverged
        ``[A]`` bool: what each move returned (:class:`~velcro_rl.robot.MoveResult`).
        poses ``[A, 6]``, peeled ``[A]``: the pose and peeled fraction after each move.
    """

    start_pose: np.ndarray
    heading: float = float("nan")
    start_peeled: float = float("nan")
    displacements: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    durations: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    wrenches: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0, spec.TACTILE_CHANNELS)))
    timestamps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    rewards: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    holding: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    success: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    diverged: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    poses: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 6)))
    peeled: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @property
    def moves(self) -> int:
        return len(self.rewards)

    def append(self, displacement, duration: float, result: MoveResult, pose, peeled: float) -> None:
        """Add one move and what it measured."""
        wrenches = np.asarray(result.wrenches, float)[None]
        if self.moves == 0:
            self.wrenches = np.zeros((0, *wrenches.shape[1:]))
            self.timestamps = np.zeros((0, wrenches.shape[1]))
        self.displacements = np.vstack([self.displacements, np.asarray(displacement, float)[None]])
        self.durations = np.append(self.durations, float(duration))
        self.wrenches = np.concatenate([self.wrenches, wrenches])
        self.timestamps = np.vstack([self.timestamps, np.asarray(result.timestamps, float)[None]])
        self.rewards = np.append(self.rewards, float(result.reward))
        self.holding = np.append(self.holding, bool(result.holding))
        self.success = np.append(self.success, bool(result.success))
        self.diverged = np.append(self.diverged, bool(result.diverged))
        self.poses = np.vstack([self.poses, np.asarray(pose, float)[None]])
        self.peeled = np.append(self.peeled, float(peeled))

    def result(self, i: int) -> MoveResult:
        """Move ``i``'s :class:`~velcro_rl.robot.MoveResult`."""
        return MoveResult(wrenches=self.wrenches[i].copy(), timestamps=self.timestamps[i].copy(),
                          reward=float(self.rewards[i]), holding=bool(self.holding[i]),
                          success=bool(self.success[i]), diverged=bool(self.diverged[i]))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording (``.npz``, atomically: a crash mid-write leaves the previous file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        arrays = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        np.savez(tmp, version=FORMAT_VERSION, heading=self.heading, start_peeled=self.start_peeled, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> EpisodeRecording:
        """Read a recording; a file that is not one (or is inconsistent) raises ``ValueError`` naming why."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                stored = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError) as err:
            raise ValueError(f"{path}: not a readable episode recording ({err})") from err
        missing = [k for k in ("version", "heading", "start_peeled", *_ARRAYS) if k not in stored]
        if missing:
            raise ValueError(f"{path}: not a velcro-rl episode recording, it lacks {missing}")
        if int(stored["version"]) != FORMAT_VERSION:
            raise ValueError(f"{path}: recording format {int(stored['version'])}, this velcro-rl reads {FORMAT_VERSION}")
        rec = cls(start_pose=stored["start_pose"], heading=float(stored["heading"]),
                  start_peeled=float(stored["start_peeled"]),
                  **{k: stored[k] for k in _ARRAYS if k != "start_pose"})
        rec.validate(str(path))
        return rec

    def validate(self, where: str = "recording") -> None:
        """``ValueError`` naming the first array whose shape disagrees with the others."""
        a = self.moves
        n = self.wrenches.shape[1] if self.wrenches.ndim == 3 else -1
        expected = {"displacements": (a, 3), "durations": (a,), "wrenches": (a, n, 12),
                    "timestamps": (a, n), "holding": (a,), "success": (a,), "diverged": (a,), "poses": (a, 6),
                    "peeled": (a,)}
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if a and got != shape:
                raise ValueError(f"{where}: {name} has shape {got}, expected {shape} for {a} moves")
        if np.shape(self.start_pose) != (6,):
            raise ValueError(f"{where}: start_pose has shape {np.shape(self.start_pose)}, expected (6,)")


class RecordingDriver(RobotDriver):
    """Wraps a driver and saves each episode it runs to ``directory/episode_<k>.npz`` (after every move).

    Args:
        driver: the driver that does the work.
        directory: where the recordings go (created).
    """

    def __init__(self, driver: RobotDriver, directory: str | os.PathLike):
        self.driver = driver
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.paths: list[Path] = []
        """The recordings written, one per episode."""
        self.recording: EpisodeRecording | None = None

    def start_episode(self) -> None:
        self.driver.start_episode()
        try:
            heading = float(self.driver.palm_heading())
        except NotImplementedError:
            heading = float("nan")
        self.recording = EpisodeRecording(start_pose=np.asarray(self.driver.pose(), float).copy(), heading=heading,
                                          start_peeled=float(self.driver.peeled_fraction()))
        self.paths.append(self.directory / f"episode_{len(self.paths):04d}.npz")
        self.recording.save(self.paths[-1])

    def pose(self) -> np.ndarray:
        return self.driver.pose()

    def palm_heading(self) -> float:
        return self.driver.palm_heading()

    def peeled_fraction(self) -> float:
        return self.driver.peeled_fraction()

    def move(self, displacement: np.ndarray, duration: float, num_samples: int) -> MoveResult:
        if self.recording is None:
            raise RuntimeError("RecordingDriver.move before start_episode")
        result = self.driver.move(displacement, duration, num_samples)
        self.recording.append(displacement, duration, result, np.asarray(self.driver.pose(), float).copy(),
                              float(self.driver.peeled_fraction()))
        self.recording.save(self.paths[-1])
        return result

    def stop(self) -> None:
        self.driver.stop()

    def close(self) -> None:
        self.driver.close()


class ReplayDriver(RobotDriver):
    """Plays a recorded episode back, move by move (every episode replays the same recording).

    Args:
        recording: an :class:`EpisodeRecording` or the path of one (``RecordingDriver``'s files).
        atol: how far (m) a requested displacement may be from the recorded one.
    """

    def __init__(self, recording: EpisodeRecording | str | os.PathLike, atol: float = 1e-9):
        self.recording = recording if isinstance(recording, EpisodeRecording) else EpisodeRecording.load(recording)
        self.recording.validate()
        self.atol = float(atol)
        self._next = 0

    def start_episode(self) -> None:
        self._next = 0

    def pose(self) -> np.ndarray:
        return (self.recording.start_pose if self._next == 0 else self.recording.poses[self._next - 1]).copy()

    def palm_heading(self) -> float:
        if math.isnan(self.recording.heading):
            return super().palm_heading()  # not recorded: grasp_frame cannot be replayed
        return self.recording.heading

    def peeled_fraction(self) -> float:
        return float(self.recording.start_peeled if self._next == 0 else self.recording.peeled[self._next - 1])

    def move(self, displacement: np.ndarray, duration: float, num_samples: int) -> MoveResult:
        rec, i = self.recording, self._next
        if i >= rec.moves:
            raise ReplayMismatchError(f"move {i} asked for, but the recording holds {rec.moves} moves")
        asked = np.asarray(displacement, float)
        if not np.allclose(asked, rec.displacements[i], rtol=0.0, atol=self.atol):
            raise ReplayMismatchError(f"move {i}: the policy asked for {asked.round(5).tolist()} m, the recording "
                                      f"moved {rec.displacements[i].round(5).tolist()} m")
        if not math.isclose(duration, rec.durations[i]) or num_samples != rec.wrenches.shape[1]:
            raise ReplayMismatchError(f"move {i}: asked for {num_samples} samples over {duration} s, recorded "
                                      f"{rec.wrenches.shape[1]} over {rec.durations[i]} s")
        self._next += 1
        return rec.result(i)
