"""``RobotEnv``: the simulated task's interface on a real arm (or on any :class:`RobotDriver`).

The env has the simulated task's observation and action specs (``velcro_rl.envs.spec``: ``tactile``
``[num_samples, 12]``, ``position`` ``[6]``, ``status`` ``[4]``; six primitives of ``delta`` metres; the
grasp-frame option) and its episode rules (success, lost hold and divergence end an episode with
discount 0, ``max_actions`` truncates with discount 1). It is a ``dm_control`` ``control.Environment``
so TorchRL's ``DMControlWrapper``, the project's transforms and its agents take it unchanged; it has no
MuJoCo physics of its own (``env.physics`` is ``None``), only its driver.

The paper's real-robot protocol (section V-B) is :class:`FrameUncertainty`: the end-effector frame is
turned at the episode's start, turning the discrete action space and the tactile frame with it, and a
random offset is added to the position observation, so the agent faces the uncertainty in rotation and
translation that the simulator draws in the surface's geometry.

Safety (the episode is ended, the arm stopped with :meth:`RobotDriver.stop`, then an error raised that
names the cause; ``reset()`` starts the next episode): a move whose target or result leaves the
:class:`Workspace`, a wrench sample late beyond the sensor deadline or missing or not finite, a pose
or reward that is not finite.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import dm_env
import numpy as np
from dm_control.rl import control

from velcro_rl.envs import frames, spec
from velcro_rl.envs.geometry import Geometry
from velcro_rl.envs.task import TaskParams, VelcroPeel
from velcro_rl.robot.driver import RobotDriver, RobotSafetyError, SensorDeadlineError, WorkspaceError, check_move


@dataclasses.dataclass(frozen=True)
class Workspace:
    """An axis-aligned box (m, the robot's base frame) the gripper must stay in."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self):
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        if low.shape != (3,) or high.shape != (3,) or not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(f"Workspace low and high must be 3 finite numbers each, got {self.low!r}, {self.high!r}")
        if not (low < high).all():
            raise ValueError(f"Workspace low must be below high on every axis, got {self.low!r}, {self.high!r}")

    def violation(self, point: np.ndarray) -> str | None:
        """Why ``point`` ``[3]`` is outside the box (naming the axis), or ``None``."""
        for axis, name in enumerate("xyz"):
            value = float(point[axis])
            if not self.low[axis] <= value <= self.high[axis]:
                return f"{name} = {value:.4f} m is outside [{self.low[axis]}, {self.high[axis]}]"
        return None


@dataclasses.dataclass(frozen=True)
class FrameUncertainty:
    """The paper's real-robot uncertainty, drawn once per episode.

    Attributes:
        yaw: turn of the agent's frame about the vertical (rad): a number, or ``(low, high)`` to draw it
            uniformly per episode. The six primitives and the tactile vectors are expressed in the turned
            frame.
        offset: ``[3]`` half-widths (m) of the uniform random offset added to the position observation.
    """

    yaw: float | tuple[float, float] = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        yaw = (self.yaw, self.yaw) if isinstance(self.yaw, (int, float)) else tuple(self.yaw)
        if len(yaw) != 2 or not all(math.isfinite(float(y)) for y in yaw) or yaw[0] > yaw[1]:
            raise ValueError(f"FrameUncertainty.yaw must be a finite angle or a (low, high) range, got {self.yaw!r}")
        offset = np.asarray(self.offset, float)
        if offset.shape != (3,) or not np.isfinite(offset).all() or (offset < 0).any():
            raise ValueError(f"FrameUncertainty.offset must be 3 half-widths >= 0 (m), got {self.offset!r}")

    def draw(self, rng: np.random.Generator) -> tuple[float, np.ndarray]:
        """``(yaw, offset)`` for one episode."""
        low, high = (self.yaw, self.yaw) if isinstance(self.yaw, (int, float)) else self.yaw
        yaw = float(low) if low == high else float(rng.uniform(low, high))
        half = np.asarray(self.offset, float)
        offset = rng.uniform(-half, half) if half.any() else np.zeros(3)
        return yaw, offset


def _yaw_matrix(yaw: float) -> np.ndarray:
    """``[3, 3]`` turn by ``yaw`` about z; entries below 1e-12 are zero, so quarter turns are exact (cos(pi/2)
    is 6e-17 in floating point, and that much sideways in a move changes the contact's history)."""
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m[np.abs(m) < 1e-12] = 0.0
    return m


class RobotEnv(control.Environment):
    """The velcro task on a :class:`RobotDriver`, with the simulated task's specs and episode rules.

    Args:
        driver: the arm, sensor and reward source (:class:`~velcro_rl.robot.SimulatedDriver`,
            :class:`~velcro_rl.robot.ReplayDriver` or a lab's own).
        params: the task's timing and moves (:class:`~velcro_rl.envs.TaskParams`, default its defaults: ``delta``,
            ``action_duration``, ``num_samples``, ``max_actions``, ``grasp_frame``). Privileged
            observations, the camera and the microphone are the simulator's and are refused here.
        workspace: the box the gripper must stay in (``None``: unchecked; set it on hardware).
        uncertainty: the paper's frame rotation and position offset (default: none).
        sensor_deadline_s: the longest a wrench sample may come after the previous one (default: two
            sample periods, ``2 * action_duration / num_samples``).
        seed: seeds the uncertainty's draws.
    """

    def __init__(self, driver: RobotDriver, params: TaskParams | None = None, *, workspace: Workspace | None = None,
                 uncertainty: FrameUncertainty | None = None, sensor_deadline_s: float | None = None, seed=None):
        # control.Environment.__init__ is not called: it needs a MuJoCo physics, and this env has a driver.
        if not isinstance(driver, RobotDriver):
            raise TypeError(f"driver must be a velcro_rl.robot.RobotDriver, got {type(driver).__name__}")
        params = TaskParams() if params is None else params
        refused = [name for name in ("privileged", "camera_size", "microphone") if getattr(params, name, False)]
        if refused:
            raise ValueError(f"RobotEnv: TaskParams {refused} are the simulator's own observations; a robot has none")
        self.driver = driver
        self.params = params
        self.workspace = workspace
        self.uncertainty = uncertainty or FrameUncertainty()
        period = params.action_duration / params.num_samples
        self.sensor_deadline_s = 2.0 * period if sensor_deadline_s is None else float(sensor_deadline_s)
        if not self.sensor_deadline_s > 0:
            raise ValueError(f"sensor_deadline_s must be > 0, got {sensor_deadline_s!r}")
        self._rng = np.random.default_rng(seed)
        # the specs' owner, and what TorchRL and the pipeline read: task.params.delta, task._random
        self._task = VelcroPeel(Geometry(), params)
        self._physics = None
        self._flat_observation = False
        self._n_sub_steps = 1
        self._step_limit = float("inf")
        self._reset_next_step = True
        self._actions = 0
        self._frame = np.eye(3)
        self._offset = np.zeros(3)
        self._turns = 0
        self._tactile = np.zeros((params.num_samples, spec.TACTILE_CHANNELS))
        self.outcome = spec.Outcome.RUNNING
        self.last_error: str | None = None
        """Why the last episode was ended for safety (``None`` if it was not)."""

    # ------------------------------------------------------------------ dm_env
    def action_spec(self):
        return self._task.action_spec(None)

    def observation_spec(self):
        return self._task.observation_spec(None)

    def reset(self) -> dm_env.TimeStep:
        self._reset_next_step = False
        self._actions = 0
        self.outcome = spec.Outcome.RUNNING
        self.last_error = None
        self.driver.start_episode()
        self._turns = frames.heading_turns(self.driver.palm_heading()) if self.params.grasp_frame else 0
        yaw, self._offset = self.uncertainty.draw(self._rng)
        self._frame = frames.turn_matrix(self._turns) @ _yaw_matrix(yaw) if yaw else frames.turn_matrix(self._turns)
        self._tactile = np.zeros((self.params.num_samples, spec.TACTILE_CHANNELS))
        return dm_env.TimeStep(dm_env.StepType.FIRST, None, None, self._observation(self._read_pose()))

    def step(self, action) -> dm_env.TimeStep:
        if self._reset_next_step:
            return self.reset()
        value = np.asarray(action).reshape(-1)
        if value.size != 1 or value[0] != int(value[0]) or not 0 <= int(value[0]) < spec.NUM_ACTIONS:
            raise ValueError(f"action must be an integer in [0, {spec.NUM_ACTIONS}), got {action!r}")
        index = int(value[0])
        displacement = self.params.delta * (self._frame @ np.asarray(spec.ACTION_DIRECTIONS[index]))
        start = self._read_pose()
        if self.workspace is not None and (why := self.workspace.violation(start[:3] + displacement)):
            self._abort(WorkspaceError(f"action {self._actions} ({index}): the move's target {why}; the arm was "
                                       "stopped before moving"))
        p = self.params
        result = self.driver.move(displacement, p.action_duration, p.num_samples)
        if why := check_move(result, p.num_samples, p.action_duration, self.sensor_deadline_s):
            self._abort(SensorDeadlineError(f"action {self._actions}: {why}; the arm was stopped"))
        pose = self._read_pose()
        if self.workspace is not None and (why := self.workspace.violation(pose[:3])):
            self._abort(WorkspaceError(f"action {self._actions}: the gripper ended at {why}; the arm was stopped"))
        self._actions += 1
        self._tactile = np.asarray(result.wrenches, dtype=float).copy()
        if result.diverged:
            self.outcome = spec.Outcome.DIVERGED
        elif result.success:
            self.outcome = spec.Outcome.SUCCESS
        elif not result.holding:
            self.outcome = spec.Outcome.LOST_HOLD
        elif self._actions >= p.max_actions:
            self.outcome = spec.Outcome.TIME_LIMIT
        observation = self._observation(pose)
        reward = float(result.reward)
        if self.outcome == spec.Outcome.RUNNING:
            return dm_env.TimeStep(dm_env.StepType.MID, reward, 1.0, observation)
        self._reset_next_step = True
        discount = 1.0 if self.outcome == spec.Outcome.TIME_LIMIT else 0.0
        return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, observation)

    def close(self) -> None:
        self.driver.close()

    # ------------------------------------------------------------------ internals
    def _read_pose(self) -> np.ndarray:
        pose = np.asarray(self.driver.pose(), dtype=float)
        if pose.shape != (6,) or not np.isfinite(pose).all():
            self._abort(RobotSafetyError(f"the driver's pose {pose!r} is not 6 finite numbers; the arm was stopped"))
        return pose

    def _abort(self, error: RobotSafetyError) -> None:
        """End the episode safely: stop the arm, remember why, raise ``error``."""
        try:
            self.driver.stop()
        finally:
            self._reset_next_step = True
            self.last_error = str(error)
        raise error

    def _to_frame(self, vectors: np.ndarray) -> np.ndarray:
        """World row vectors ``[..., 3]`` in the agent's frame (``frames.to_frame`` for quarter turns)."""
        if np.array_equal(self._frame, np.eye(3)):
            return np.array(vectors, dtype=float)
        return np.asarray(vectors) @ self._frame

    def _observation(self, pose: np.ndarray) -> collections.OrderedDict:
        n = self._tactile.shape[0]
        obs = collections.OrderedDict()
        obs[spec.TACTILE] = self._to_frame(self._tactile.reshape(n, 4, 3)).reshape(n, spec.TACTILE_CHANNELS)
        position = self._to_frame(pose.reshape(2, 3)).reshape(6)
        position[:3] += self._offset
        obs[spec.POSITION] = position
        status = np.zeros(4)
        status[spec.STATUS_SUCCESS] = self.outcome == spec.Outcome.SUCCESS
        status[spec.STATUS_LOST_HOLD] = self.outcome == spec.Outcome.LOST_HOLD
        status[spec.STATUS_DIVERGED] = self.outcome == spec.Outcome.DIVERGED
        status[spec.STATUS_PEELED] = self.driver.peeled_fraction()
        obs[spec.STATUS] = status
        return obs
