"""``SimulatedDriver``: the simulator behind the driver protocol, so the robot chain runs without hardware.

The driver moves the simulator's gripper exactly as the simulated task does (the same quintic move of
``steps_per_action`` MuJoCo steps, the same tactile samples, the simulator's hook count as the reward),
so ``RobotEnv(SimulatedDriver(g, seed=s))`` plays the same episodes as ``velcro_rl.envs.load(g, seed=s)``
(``tests/test_robot.py`` compares them observation by observation, and a trained agent's outcomes).
:func:`load_simulated` is a drop-in for ``velcro_rl.envs.load``: ``python -m velcro_rl.evaluate
env_factory=velcro_rl.robot:load_simulated ...`` evaluates an agent through the robot env.
"""

from __future__ import annotations

import numpy as np

from velcro_rl.envs import spec
from velcro_rl.envs.registry import load, split_params
from velcro_rl.envs.task import GeometrySource
from velcro_rl.robot.driver import MoveResult, RobotDriver
from velcro_rl.robot.env import FrameUncertainty, RobotEnv, Workspace


class SimulatedDriver(RobotDriver):
    """A :class:`RobotDriver` backed by the velcro simulator.

    Args:
        geometry: what ``velcro_rl.envs.load`` takes: a name (redrawn every episode), a ``Geometry``,
            a ``GeometryDistribution`` or a callable.
        seed: seeds the geometry draws (as ``load``'s ``seed``).
        **params: ``TaskParams`` / ``ModelParams`` overrides, as for ``load``.
    """

    def __init__(self, geometry: str | GeometrySource, seed=None, **params):
        self._env = load(geometry, seed=seed, **params)
        self.physics = self._env.physics
        self.params = self._env.task.params
        self.stops = 0
        """How many times :meth:`stop` was called (the safety path's tests read it)."""

    @property
    def geometry(self):
        """This episode's geometry."""
        return self._env.task.geometry

    def start_episode(self) -> None:
        self._env.reset()  # draws the geometry and grasps the tab, as the simulated env's reset

    def pose(self) -> np.ndarray:
        return np.nan_to_num(self.physics.gripper_pose())

    def palm_heading(self) -> float:
        return float(self.physics.palm_heading())

    def peeled_fraction(self) -> float:
        return float(self.physics.peeled_fraction())

    def move(self, displacement: np.ndarray, duration: float, num_samples: int) -> MoveResult:
        p = self.params
        if duration != p.action_duration or num_samples != p.num_samples:
            raise ValueError(f"SimulatedDriver was built for {p.num_samples} samples over {p.action_duration} s "
                             f"moves, asked for {num_samples} over {duration} s: pass the same TaskParams")
        physics = self.physics
        physics.begin_move(np.asarray(displacement, dtype=float), p.steps_per_action)
        physics.step(p.steps_per_action)
        samples = np.zeros((p.num_samples, spec.TACTILE_CHANNELS))
        recorded = np.asarray(physics.tactile_samples[: p.num_samples]).reshape(-1, spec.TACTILE_CHANNELS)
        samples[: len(recorded)] = recorded  # zero-padded when the move stopped early, as the task does
        return MoveResult(
            wrenches=np.nan_to_num(samples, nan=0.0, posinf=0.0, neginf=0.0),
            timestamps=(np.arange(1, p.num_samples + 1) * (p.action_duration / p.num_samples)),
            reward=float(physics.hooks_broken_in_move()),
            holding=bool(physics.holding()),
            success=not bool(physics.hooks_attached().any()),
            diverged=bool(physics.diverged),
        )

    def stop(self) -> None:
        self.stops += 1  # the simulated arm moves only inside move(): nothing to halt


def load_simulated(name_or_geometry, seed=None, *, workspace: Workspace | None = None,
                   uncertainty: FrameUncertainty | None = None, **params) -> RobotEnv:
    """``RobotEnv(SimulatedDriver(...))`` with ``velcro_rl.envs.load``'s signature (an ``env_factory``)."""
    task_params, _ = split_params(**params)
    return RobotEnv(SimulatedDriver(name_or_geometry, seed=seed, **params), task_params, workspace=workspace,
                    uncertainty=uncertainty, seed=seed)
