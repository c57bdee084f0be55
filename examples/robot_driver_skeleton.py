"""A skeleton of a lab's robot driver: fill in the five marked methods for your arm and sensor.

Run it as it is to see the chain work on the simulator instead of hardware (``--simulate``, the default
here): a trained agent from ``pretrained/`` or a run directory, through ``RobotEnv``, the project's TorchRL
pipeline and your driver::

    python examples/robot_driver_skeleton.py --agent outputs/<run> --episodes 2

docs/robot.md explains each method, the frames and units, and the safety rules.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from velcro_rl.robot import MoveResult, RecordingDriver, RobotDriver, RobotEnv, SimulatedDriver, Workspace


class MyArmDriver(RobotDriver):
    """Your arm, wrench sensor and reward source. Replace every ``raise NotImplementedError``."""

    def __init__(self, arm, sensor, reward_source):
        self.arm, self.sensor, self.reward_source = arm, sensor, reward_source

    def start_episode(self) -> None:
        # Move to the grasp pose, close the gripper on the tab, wait for the operator's go.
        raise NotImplementedError

    def pose(self) -> np.ndarray:
        # [x, y, z] of the gripper (m, base frame) and its three hinge deviations from the grasp (rad).
        raise NotImplementedError

    def move(self, displacement: np.ndarray, duration: float, num_samples: int) -> MoveResult:
        # Start a Cartesian move by `displacement` lasting `duration` s; read the sensor num_samples times,
        # evenly (30 Hz for the default 15 samples in 0.5 s), keeping each sample's time since the start.
        start = time.monotonic()
        wrenches, stamps = [], []
        for _ in range(num_samples):
            wrenches.append(np.zeros(12))  # fingertip 1 force, torque; fingertip 2 force, torque
            stamps.append(time.monotonic() - start)
        raise NotImplementedError  # then: MoveResult(np.array(wrenches), np.array(stamps), reward, holding, ...)

    def stop(self) -> None:
        # The safety stop: halt the arm now (called before RobotEnv raises a RobotSafetyError).
        raise NotImplementedError

    def peeled_fraction(self) -> float:
        return float("nan")  # unknown on hardware unless the reward source counts it


def main() -> None:
    from velcro_rl import pretrained
    from velcro_rl.envs import test_set
    from velcro_rl.evaluation.rollouts import run_qnet_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", required=True, help="a shipped agent's name, a run directory or a checkpoint")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--record", help="also record each episode (RecordingDriver) into this folder")
    args = p.parse_args()
    agent = pretrained.load(args.agent)

    def robot_env(geometry, seed=None, **params):
        """The loader the agent's pipeline calls per episode (``velcro_rl.envs.load``'s signature): a
        RobotEnv on the simulator here; on hardware, build MyArmDriver instead (the geometry is then the
        real one, set up by the operator)."""
        simulated = SimulatedDriver(geometry, seed=seed, **params)
        driver = RecordingDriver(simulated, args.record) if args.record else simulated
        return RobotEnv(driver, simulated.params, workspace=Workspace(low=(-1.5, -1.5, -0.5), high=(1.5, 1.5, 1.5)),
                        seed=seed)

    # the agent's own pipeline (macro-actions, tactile history, its normaliser) over the robot env
    results = run_qnet_episodes(agent.qnet, agent.env_cfg, test_set(2)[: args.episodes], agent.norm_state, robot_env,
                                seed=0)
    for r in results:
        print(f"episode {r.index}: success={r.success} return={r.episode_return:.0f} actions={r.finish_time}")


if __name__ == "__main__":
    main()
