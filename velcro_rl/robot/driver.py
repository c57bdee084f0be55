"""The driver protocol: what :class:`~velcro_rl.robot.RobotEnv` needs from an arm, a sensor and a reward source.

A lab implements :class:`RobotDriver` for its hardware (docs/robot.md has a skeleton): five methods, no
learning code. Everything else -- the observation and action specs, macro-actions, the tactile history,
normalisation, the agents -- is the simulator's pipeline, unchanged.

Frames and units are the simulator's (``velcro_rl.envs.spec``): metres and radians in the robot's base
frame, z up; a wrench sample is ``[12]``: the first fingertip's force (N) and torque (N m), then the
second's. A lab with one wrist sensor fills both halves with half its wrench (the tab's net load is their
sum, which is what the default ``net`` stop rule reads); an agent trained on two fingertips then sees no
grip squeeze, so train it with ``env.tactile_basis=net_grip`` to match.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from velcro_rl.envs import spec


class RobotSafetyError(RuntimeError):
    """The episode was ended because the arm, its sensor or its reward broke a safety rule; the arm
    was stopped (:meth:`RobotDriver.stop`) before this was raised. Call ``reset()`` to go on."""


class WorkspaceError(RobotSafetyError):
    """A move would leave, or left, the configured workspace box."""


class SensorDeadlineError(RobotSafetyError):
    """The wrench sensor missed its deadline (a sample late, missing or not finite)."""


class ReplayMismatchError(RuntimeError):
    """A :class:`~velcro_rl.robot.ReplayDriver` was asked for a move the recording does not hold."""


@dataclasses.dataclass
class MoveResult:
    """What one primitive move measured.

    Attributes:
        wrenches: ``[num_samples, 12]`` fingertip wrenches sampled evenly over the move (see the module
            docstring for the layout).
        timestamps: ``[num_samples]`` seconds from the move's start at which each sample was taken.
        reward: hooks released during the move, from the lab's reward source (the simulator's count,
            :class:`velcro_rl.audio.AudioRewardEstimator` on the move's sound, an operator's count).
        holding: the gripper still holds the tab after the move.
        success: the strip is fully peeled (from the reward source or the operator).
        diverged: the simulator's divergence flag (always False on hardware).
    """

    wrenches: np.ndarray
    timestamps: np.ndarray
    reward: float
    holding: bool
    success: bool = False
    diverged: bool = False


class RobotDriver(abc.ABC):
    """The arm, its sensor and its reward source, as :class:`~velcro_rl.robot.RobotEnv` drives them.

    The env calls :meth:`start_episode` on reset, then per primitive :meth:`pose` (to check the
    workspace) and :meth:`move`; :meth:`stop` whenever it ends an episode for safety. Implementations
    must be position-controlled: ``move`` returns when the commanded displacement is done (or the
    hold was lost), with the samples taken during it.
    """

    @abc.abstractmethod
    def start_episode(self) -> None:
        """Bring the arm to the episode's start: the tab held in the pinch, the strip attached, the
        wrist at its grasp orientation (on hardware: an operator resets the strip and confirms)."""

    @abc.abstractmethod
    def pose(self) -> np.ndarray:
        """``[6]``: the gripper's position (m) and its three hinge deviations from the grasp (rad),
        as ``velcro_rl.envs.spec.POSITION``."""

    @abc.abstractmethod
    def move(self, displacement: np.ndarray, duration: float, num_samples: int) -> MoveResult:
        """Move the gripper by ``displacement`` ``[3]`` (m, base frame) in ``duration`` seconds along
        a smooth profile, reading the wrench sensor ``num_samples`` times evenly over the move."""

    def stop(self) -> None:
        """Halt the arm now (a safety stop; the default does nothing: override it on hardware)."""

    def peeled_fraction(self) -> float:
        """The fraction peeled so far in ``[0, 1]``, or NaN where the lab cannot tell (the default): a
        diagnostic of the ``status`` observation only, never a policy input."""
        return float("nan")

    def palm_heading(self) -> float:
        """The palm's yaw at the grasp (rad about +z from +x); used by ``grasp_frame=True`` only."""
        raise NotImplementedError(f"{type(self).__name__} does not report the palm heading needed by grasp_frame")

    def close(self) -> None:
        """Release the hardware (connections, threads)."""


def check_move(result: MoveResult, num_samples: int, duration: float, deadline_s: float) -> str | None:
    """Why ``result`` cannot be trusted, or ``None``: wrong shapes, a sample missing, late or not finite,
    or a reward that is not a finite number. ``deadline_s``: the longest a sample may come after the
    previous one (the first after the move's start)."""
    wrenches = np.asarray(result.wrenches)
    if wrenches.shape != (num_samples, spec.TACTILE_CHANNELS):
        return f"the wrench samples have shape {wrenches.shape}, expected ({num_samples}, {spec.TACTILE_CHANNELS})"
    if not np.isfinite(wrenches).all():
        row = int(np.flatnonzero(~np.isfinite(wrenches).all(axis=1))[0])
        return f"wrench sample {row} is not finite"
    times = np.asarray(result.timestamps, dtype=float)
    if times.shape != (num_samples,) or not np.isfinite(times).all():
        return f"the sample timestamps have shape {times.shape} or are not finite, expected ({num_samples},) seconds"
    gaps = np.diff(np.concatenate([[0.0], times]))
    late = int(np.argmax(gaps))
    if gaps[late] > deadline_s:
        return (f"wrench sample {late} came {gaps[late] * 1000:.1f} ms after the previous one, past the "
                f"{deadline_s * 1000:.1f} ms deadline")
    if (gaps < 0).any():
        return f"the sample timestamps run backwards at sample {int(np.argmin(gaps))}"
    if times[-1] > duration + deadline_s:
        return f"the last sample came at {times[-1]:.3f} s, after the {duration:.3f} s move and its deadline"
    if not np.isfinite(float(result.reward)) or float(result.reward) < 0:
        return f"the reward source gave {result.reward!r} hooks (a finite count >= 0 is needed)"
    return None
