"""From simulation to a robot: the simulated task's interface on a driver that a lab writes for its arm.

``RobotEnv(driver, params)`` is a ``dm_env`` environment (a ``dm_control`` ``control.Environment``) with
the simulated task's observation and action specs, so the TorchRL pipeline and a trained agent run on it
unchanged. Drivers: :class:`SimulatedDriver` (the simulator behind the protocol: the whole chain without
hardware), :class:`ReplayDriver` (a recorded episode, for offline checks of a lab's recordings; record
one with :class:`RecordingDriver`), and a lab's own :class:`RobotDriver` (docs/robot.md).

    from velcro_rl.robot import RobotEnv, SimulatedDriver
    env = RobotEnv(SimulatedDriver("case2", seed=0))
    timestep = env.reset()
"""

from velcro_rl.robot.driver import (
    MoveResult,
    ReplayMismatchError,
    RobotDriver,
    RobotSafetyError,
    SensorDeadlineError,
    WorkspaceError,
)
from velcro_rl.robot.env import FrameUncertainty, RobotEnv, Workspace
from velcro_rl.robot.recording import EpisodeRecording, RecordingDriver, ReplayDriver
from velcro_rl.robot.simulated import SimulatedDriver, load_simulated

__all__ = [
    "EpisodeRecording",
    "FrameUncertainty",
    "MoveResult",
    "RecordingDriver",
    "ReplayDriver",
    "ReplayMismatchError",
    "RobotDriver",
    "RobotEnv",
    "RobotSafetyError",
    "SensorDeadlineError",
    "SimulatedDriver",
    "Workspace",
    "WorkspaceError",
    "load_simulated",
]
