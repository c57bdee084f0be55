"""``velcro_rl.robot``: the robot env on the real simulator (SimulatedDriver) and on recordings (ReplayDriver).

The claims: the robot env has the simulated task's interface and plays its episodes exactly; it passes
dm_env's conformance checks with both drivers; a trained agent gets the same outcomes through it; a
recording replays; the paper's frame uncertainty turns actions and observations; unsafe moves, late
sensors and bad rewards end the episode with the arm stopped and an error naming the cause.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_pretrained import trained_run  # noqa: F401 (a fixture: the tiny real-simulator run)

from velcro_rl import pretrained
from velcro_rl.envs import TaskParams, load, spec, test_set
from velcro_rl.robot import (
    EpisodeRecording,
    FrameUncertainty,
    RecordingDriver,
    ReplayDriver,
    ReplayMismatchError,
    RobotEnv,
    RobotSafetyError,
    SensorDeadlineError,
    SimulatedDriver,
    Workspace,
    WorkspaceError,
    load_simulated,
)

GEOMETRY = test_set(2)[0]
SHORT = {"max_actions": 25}


def _play(env, actions):
    """Timesteps of ``env`` from a reset through ``actions`` (stopping at the episode's end)."""
    steps = [env.reset()]
    for a in actions:
        steps.append(env.step(a))
        if steps[-1].last():
            break
    return steps


def _assert_same_steps(a, b):
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b)):
        assert (x.step_type, x.reward, x.discount) == (y.step_type, y.reward, y.discount), i
        assert list(x.observation) == list(y.observation)
        for key in x.observation:
            assert np.array_equal(x.observation[key], y.observation[key]), (i, key)


@pytest.mark.parametrize("grasp_frame, pull", [(False, 1), (True, 0)])
def test_the_simulated_driver_plays_the_simulated_envs_episodes(grasp_frame, pull):
    """Case 3's first geometry heads along the world's -x: two quarter turns from the grasp frame, so the
    frame's +x (action 0) is the world's -x (action 1). Random actions, mostly that pull."""
    geometry = test_set(3)[0]
    others = [a for a in range(6) if a != pull]
    actions = np.random.default_rng(0).choice([pull, pull, pull, *others], 60)
    sim = load(geometry, seed=4, grasp_frame=grasp_frame, max_actions=60)
    robot = load_simulated(geometry, seed=4, grasp_frame=grasp_frame, max_actions=60)
    assert robot.observation_spec() == sim.observation_spec() and robot.action_spec() == sim.action_spec()
    a, b = _play(sim, actions), _play(robot, actions)
    _assert_same_steps(a, b)
    assert b[-1].last() and robot.outcome == sim.task.outcome and robot._turns == sim.task.frame_turns
    assert robot._turns == (2 if grasp_frame else 0)
    assert sum(s.reward for s in b[1:]) > 0  # the episode peeled something: the comparison is not vacuous


class SimulatedRobotEnvConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """dm_env's own checks, with an action sequence that reaches the time limit (an episode's end)."""

    def make_object_under_test(self):
        return load_simulated(GEOMETRY, seed=0, **SHORT)

    def make_action_sequence(self):
        rng = np.random.default_rng(1)
        for _ in range(SHORT["max_actions"] + 5):
            yield np.int64(rng.integers(6))


RECORDED = test_set(3)[0]
RECORDED_ACTIONS = [1, 1, 4, 1, 1, 1, 1, 1, 4, 1, 1, 1]  # peels 18 hooks, ends at the 12-action limit


def _record(directory: Path) -> Path:
    driver = RecordingDriver(SimulatedDriver(RECORDED, seed=0, max_actions=len(RECORDED_ACTIONS)), directory)
    env = RobotEnv(driver, TaskParams(max_actions=len(RECORDED_ACTIONS)))
    steps = _play(env, RECORDED_ACTIONS)
    assert steps[-1].last() and len(steps) == len(RECORDED_ACTIONS) + 1
    return driver.paths[-1]


class ReplayRobotEnvConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """The same checks on a recording (every episode replays it; the actions are the recorded ones)."""

    def make_object_under_test(self):
        import tempfile

        path = _record(Path(tempfile.mkdtemp()))
        return RobotEnv(ReplayDriver(path), TaskParams(max_actions=len(RECORDED_ACTIONS)))

    def make_action(self):
        return np.int64(RECORDED_ACTIONS[0])

    def make_action_sequence(self):
        yield from (np.int64(a) for a in RECORDED_ACTIONS + [0] + RECORDED_ACTIONS)


def test_a_recording_replays_the_episode_and_refuses_another_move(tmp_path):
    path = _record(tmp_path)
    live = _play(load_simulated(RECORDED, seed=0, max_actions=len(RECORDED_ACTIONS)), RECORDED_ACTIONS)
    replay = RobotEnv(ReplayDriver(path), TaskParams(max_actions=len(RECORDED_ACTIONS)))
    _assert_same_steps(_play(replay, RECORDED_ACTIONS), live)
    replay.reset()
    replay.step(RECORDED_ACTIONS[0])
    with pytest.raises(ReplayMismatchError, match=r"move 1: the policy asked for \[0.015"):
        replay.step(0)  # +x, where the recording moved -x


def test_a_corrupt_or_foreign_recording_is_refused_by_name(tmp_path):
    path = _record(tmp_path)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable episode recording"):
        ReplayDriver(tmp_path / "junk.npz")
    data = dict(np.load(path))
    np.savez(tmp_path / "partial.npz", **{k: v for k, v in data.items() if k != "rewards"})
    with pytest.raises(ValueError, match=r"lacks \['rewards'\]"):
        ReplayDriver(tmp_path / "partial.npz")
    data["poses"] = data["poses"][:-1]
    np.savez(tmp_path / "short.npz", **data)
    with pytest.raises(ValueError, match="poses has shape"):
        EpisodeRecording.load(tmp_path / "short.npz")


@pytest.fixture(scope="module")
def trained_agent(trained_run, tmp_path_factory):
    """The tiny real-simulator run of tests/test_pretrained.py, exported as an agent folder."""
    return pretrained.load(pretrained.export(trained_run, tmp_path_factory.mktemp("agent") / "agent"))


def test_a_trained_agent_gets_the_simulated_outcomes_through_the_robot_env(trained_agent):
    geometries = test_set(2)[:2]
    simulated = trained_agent.evaluate(geometries)
    robot = trained_agent.evaluate(geometries, env_factory="velcro_rl.robot:load_simulated")
    assert [r.to_dict() for r in robot] == [r.to_dict() for r in simulated]
    assert all(r.decisions > 0 and r.geometry is not None for r in robot)


def test_the_paper_frame_uncertainty_turns_actions_and_observations():
    """A quarter turn of the agent's frame: its +y is the world's -x (the recorded geometry's pull), its +x
    the world's +y; observations turn back, and the position carries the episode's offset (drawn within
    the half-widths, seeded)."""
    turned = RobotEnv(SimulatedDriver(RECORDED, seed=0), uncertainty=FrameUncertainty(math.pi / 2, (0.01, 0.02, 0.0)),
                      seed=3)
    world = load(RECORDED, seed=0)
    a, b = world.reset(), turned.reset()
    offset = b.observation[spec.POSITION][:3] - a.observation[spec.POSITION][[1, 0, 2]] * [1, -1, 1]
    assert 0 < abs(offset[0]) <= 0.01 and 0 < abs(offset[1]) <= 0.02 and offset[2] == 0
    peeled = 0.0
    for agent_action, world_action in ((2, 1), (2, 1), (4, 4), (2, 1), (2, 1), (0, 2)):
        a, b = world.step(world_action), turned.step(agent_action)
        assert a.mid() and b.mid() and b.reward == a.reward  # a quarter turn is exact: the same moves
        peeled += a.reward
        world_tactile = a.observation[spec.TACTILE].reshape(-1, 4, 3)
        expected = np.stack([world_tactile[..., 1], -world_tactile[..., 0], world_tactile[..., 2]], -1)
        assert np.array_equal(b.observation[spec.TACTILE].reshape(-1, 4, 3), expected)
        pos = b.observation[spec.POSITION][:3] - offset
        np.testing.assert_allclose(pos, a.observation[spec.POSITION][[1, 0, 2]] * [1, -1, 1], rtol=0, atol=1e-12)
    assert peeled > 0  # the moves peeled: the turned actions pulled where the world's did
    with pytest.raises(ValueError, match="FrameUncertainty.offset"):
        FrameUncertainty(offset=(0.1, -0.1, 0.0))


class FaultyDriver(SimulatedDriver):
    """The simulator with one fault injected into its measurements."""

    def __init__(self, fault: str, **kw):
        super().__init__(GEOMETRY, seed=0, **kw)
        self.fault = fault

    def move(self, displacement, duration, num_samples):
        result = super().move(displacement, duration, num_samples)
        if self.fault == "late":
            result.timestamps[7:] += 0.2  # sample 7 arrives 200 ms late
        elif self.fault == "nan":
            result.wrenches[3, 2] = np.nan
        elif self.fault == "reward":
            result.reward = float("nan")
        return result


@pytest.mark.parametrize("fault, error, words", [
    ("late", SensorDeadlineError, "wrench sample 7 came 233.3 ms after the previous one, past the 66.7 ms deadline"),
    ("nan", SensorDeadlineError, "wrench sample 3 is not finite"),
    ("reward", SensorDeadlineError, "the reward source gave nan hooks"),
])
def test_a_faulty_sensor_or_reward_ends_the_episode_with_the_arm_stopped(fault, error, words):
    driver = FaultyDriver(fault)
    env = RobotEnv(driver)
    env.reset()
    with pytest.raises(error, match=words):
        env.step(0)
    assert driver.stops == 1 and words in env.last_error
    assert env.step(0).step_type == dm_env.StepType.FIRST  # the next step starts a new episode


def test_a_move_out_of_the_workspace_is_refused_before_the_arm_moves():
    driver = SimulatedDriver(GEOMETRY, seed=0)
    env = RobotEnv(driver, workspace=Workspace(low=(-2.0, -2.0, -2.0), high=(2.0, 2.0, 2.0)))
    start = env.reset().observation[spec.POSITION][:3]
    env.step(0)
    tight = RobotEnv(driver, workspace=Workspace(low=(-2.0, -2.0, -2.0), high=(2.0, 2.0, float(start[2]) + 0.01)))
    tight.reset()
    before = driver.pose().copy()
    with pytest.raises(WorkspaceError, match=r"action 0 \(4\): the move's target z = .* is outside"):
        tight.step(4)  # +z by 1.5 cm crosses the ceiling 1 cm above the start
    assert np.array_equal(driver.pose(), before) and driver.stops == 1
    assert isinstance(WorkspaceError("x"), RobotSafetyError)
    with pytest.raises(ValueError, match="low must be below high"):
        Workspace(low=(0, 0, 1), high=(1, 1, 1))


def test_the_robot_refuses_the_simulators_own_observations_and_bad_drivers():
    with pytest.raises(ValueError, match=r"\['privileged'\] are the simulator's own"):
        RobotEnv(SimulatedDriver(GEOMETRY), TaskParams(privileged=True))
    with pytest.raises(TypeError, match="RobotDriver"):
        RobotEnv(object())
    mismatched = RobotEnv(SimulatedDriver(GEOMETRY), TaskParams(num_samples=10))
    mismatched.reset()
    with pytest.raises(ValueError, match="SimulatedDriver was built for 15 samples"):
        mismatched.step(0)


def test_the_driver_skeleton_runs_an_agent_through_the_robot_env_and_records_it(trained_agent, tmp_path):
    """examples/robot_driver_skeleton.py, as a lab would first run it: on the simulator, recording."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    agent_dir = trained_agent.info["checkpoint"]
    proc = subprocess.run([sys.executable, "examples/robot_driver_skeleton.py", "--agent", agent_dir, "--episodes", "1",
                           "--record", str(tmp_path / "rec")], check=False, cwd=root, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    expected = trained_agent.evaluate(test_set(2)[:1])[0]
    assert f"episode 0: success={expected.success} return={expected.episode_return:.0f}" in proc.stdout
    recording = EpisodeRecording.load(tmp_path / "rec" / "episode_0000.npz")
    assert recording.moves == expected.finish_time and recording.rewards.sum() == expected.episode_return
    sys.path.insert(0, str(root / "examples"))
    from robot_driver_skeleton import MyArmDriver

    with pytest.raises(NotImplementedError):
        MyArmDriver(None, None, None).start_episode()  # complete as a RobotDriver, empty as hardware code
