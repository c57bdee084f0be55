"""A tiny stand-in for the velcro simulator: a genuine dm_control ``control.Environment``.

It reproduces the *interface* of ``velcro_rl.envs.load(...)`` (observation names, shapes and dtypes from
``velcro_rl.envs.spec``, ``DiscreteArray(6)`` actions, integer "hooks broken" rewards, discount-0
terminations on success and on lost hold, discount-1 truncation at the action limit), not its physics.

Model: a point-mass "gripper" on three slide joints (x, y, z) tracked by position servos, holding the
handle of a strip that lies on the table (z = 0) along a seeded in-plane direction ``u``. ``NUM_HOOKS``
hooks sit along the strip. The peeled part of the strip is an inextensible-ish tension-only spring from the
gripper to the first attached hook: pulling away from that boundary raises the tension, which breaks the
hook (reward 1 per hook) and moves the boundary on, adding slack. The tension acts back on the gripper, so
hard pulls are slowed; the table (joint limit at z = 0) blocks downward moves. Tactile samples are the
tension split between the two fingers plus an opposite ``GRIP_FORCE`` squeeze on each pad (as real
fingertip sensors read it), with small seeded noise: the net force is strong while peeling and weak in
slack -- enough to exercise both macro-action stop rules.

Episode ends: success (all hooks broken, discount 0), lost hold (gripper pushed within ``LOST_HOLD_Z`` of
the table, discount 0), time limit (``time_limit`` actions, discount 1).
"""

from __future__ import annotations

import collections

import mujoco as mj
import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from velcro_rl.envs import spec as S

NUM_HOOKS = 16
HOOK_SPACING = 0.03
N_SAMPLES = 15
STEPS_PER_SAMPLE = 4
TIMESTEP = 2.0**-7  # exact in binary, so control.Environment's step limit is an exact integer
DELTA = 0.06
START_Z = 0.03
LOST_HOLD_Z = 0.006
STIFFNESS = 3000.0  # N/m, strip tension per metre of stretch
BREAK_FORCE = 30.0  # N, mean hook strength
GRIP_FORCE = 10.0  # N, squeeze of each pad on the tab (opposite on the two fingers, cancels in the sum)

_XML = """
<mujoco model="fake_velcro">
  <option timestep="{dt}" gravity="0 0 0" integrator="implicitfast"/>
  <worldbody>
    <geom name="table" type="plane" size="1 1 0.01" contype="0" conaffinity="0"/>
    <body name="gripper" pos="0 0 0">
      <joint name="gx" type="slide" axis="1 0 0" damping="40" range="-0.6 0.6" limited="true"/>
      <joint name="gy" type="slide" axis="0 1 0" damping="40" range="-0.6 0.6" limited="true"/>
      <joint name="gz" type="slide" axis="0 0 1" damping="40" range="0 0.6" limited="true"/>
      <geom name="palm" type="box" size="0.02 0.02 0.01" mass="0.5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <position name="ax" joint="gx" kp="3000" forcerange="-40 40" forcelimited="true"/>
    <position name="ay" joint="gy" kp="3000" forcerange="-40 40" forcelimited="true"/>
    <position name="az" joint="gz" kp="3000" forcerange="-40 40" forcelimited="true"/>
  </actuator>
</mujoco>
"""


class FakeVelcroPhysics(mujoco.Physics):
    """Physics with named accessors for the fake gripper."""

    def gripper_position(self) -> np.ndarray:
        """Gripper xyz (m)."""
        return self.data.qpos[:3].copy()

    def set_targets(self, target: np.ndarray) -> None:
        """Position-servo targets (m)."""
        self.data.ctrl[:3] = target

    def apply_force(self, force: np.ndarray) -> None:
        """External force on the gripper body (N, world frame)."""
        self.data.xfrc_applied[1, :3] = force


def _quintic(s: float) -> float:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class FakeVelcroTask(base.Task):
    """Peel a strip of ``NUM_HOOKS`` hooks by pulling the handle; see the module docstring."""

    def __init__(self, random=None, privileged: bool = False, yaw: float | None = None):
        super().__init__(random=random)
        self._privileged = privileged
        self._fixed_yaw = yaw
        self.delta = DELTA

    # -- episode ------------------------------------------------------------------------------------
    def initialize_episode(self, physics: FakeVelcroPhysics) -> None:
        yaw = self._fixed_yaw if self._fixed_yaw is not None else self.random.uniform(-np.pi, np.pi)
        self._u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        self._lateral = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        self._handle = np.array([*self.random.uniform(-0.05, 0.05, size=2), 0.0])
        self._hook_pos = self._handle + np.outer(HOOK_SPACING * np.arange(1, NUM_HOOKS + 1), self._u)
        self._strength = BREAK_FORCE * self.random.uniform(0.8, 1.2, size=NUM_HOOKS)
        self._n_broken = 0
        self._new_broken = 0
        self._lost_hold = False
        start = self._handle + np.array([0.0, 0.0, START_Z])
        physics.data.qpos[:3] = start
        physics.data.qvel[:] = 0.0
        physics.set_targets(start)
        physics.apply_force(np.zeros(3))
        self._tactile = np.zeros((N_SAMPLES, S.TACTILE_CHANNELS))
        self._end_step = False

    def _tension(self, pos: np.ndarray) -> np.ndarray:
        """Tension force on the gripper from the peeled part of the strip (zero when slack)."""
        if self._n_broken >= NUM_HOOKS:
            return np.zeros(3)
        boundary = self._hook_pos[self._n_broken]
        vec = boundary - pos
        dist = np.linalg.norm(vec)
        slack = HOOK_SPACING * (self._n_broken + 1) + START_Z
        stretch = dist - slack
        if stretch <= 0.0:
            return np.zeros(3)
        return STIFFNESS * stretch * vec / dist

    # -- step -----------------------------------------------------------------------------------------
    def before_step(self, action, physics: FakeVelcroPhysics) -> None:
        action = int(np.asarray(action).reshape(-1)[0])
        direction = np.asarray(S.ACTION_DIRECTIONS[action])
        start = physics.gripper_position()
        goal = start + DELTA * direction
        self._new_broken = 0
        for i in range(N_SAMPLES):
            physics.set_targets(start + _quintic((i + 1) / N_SAMPLES) * (goal - start))
            for _ in range(STEPS_PER_SAMPLE):
                force = self._tension(physics.gripper_position())
                physics.apply_force(force)
                with physics.check_invalid_state():
                    mj.mj_step(physics.model.ptr, physics.data.ptr)
                # hooks break one at a time when the tension passes their strength
                while self._n_broken < NUM_HOOKS and np.linalg.norm(force) > self._strength[self._n_broken]:
                    self._n_broken += 1
                    self._new_broken += 1
                    force = self._tension(physics.gripper_position())
            force = self._tension(physics.gripper_position())
            noise = self.random.normal(0.0, 0.05, size=S.TACTILE_CHANNELS)
            half = -0.5 * force  # the fingers feel the reaction
            torque = 0.01 * np.array([-half[1], half[0], 0.0])  # (0, 0, 1 cm) x half
            squeeze = GRIP_FORCE * self._lateral
            self._tactile[i, 0:3] = half + squeeze
            self._tactile[i, 3:6] = torque
            self._tactile[i, 6:9] = half - squeeze
            self._tactile[i, 9:12] = -torque
            self._tactile[i] += noise
        physics.apply_force(np.zeros(3))
        self._lost_hold = physics.gripper_position()[2] < LOST_HOLD_Z

    def get_reward(self, physics) -> float:
        return float(self._new_broken)

    def get_termination(self, physics):
        if self._n_broken >= NUM_HOOKS or self._lost_hold:
            return 0.0
        return None

    # -- observations ---------------------------------------------------------------------------------
    def get_observation(self, physics: FakeVelcroPhysics):
        obs = collections.OrderedDict()
        obs[S.TACTILE] = self._tactile.copy()
        pos = physics.gripper_position()
        obs[S.POSITION] = np.concatenate([pos, np.zeros(3)])
        status = np.zeros(4)
        success = self._n_broken >= NUM_HOOKS
        status[S.STATUS_SUCCESS] = float(success)
        status[S.STATUS_LOST_HOLD] = float(self._lost_hold and not success)
        status[S.STATUS_PEELED] = self._n_broken / NUM_HOOKS
        obs[S.STATUS] = status
        if self._privileged:
            idx = min(self._n_broken, NUM_HOOKS - 1)
            obs[S.BOUNDARY_POINT] = self._hook_pos[idx].copy()
            obs[S.BOUNDARY_NORMAL] = np.array([0.0, 0.0, 1.0])
            obs[S.BOUNDARY_DIRECTION] = self._u.copy()
        return obs

    def observation_spec(self, physics):
        out = collections.OrderedDict()
        out[S.TACTILE] = specs.Array((N_SAMPLES, S.TACTILE_CHANNELS), np.float64, name=S.TACTILE)
        out[S.POSITION] = specs.Array((6,), np.float64, name=S.POSITION)
        out[S.STATUS] = specs.Array((4,), np.float64, name=S.STATUS)
        if self._privileged:
            for key in S.PRIVILEGED_KEYS:
                out[key] = specs.Array((3,), np.float64, name=key)
        return out

    def action_spec(self, physics):
        return specs.DiscreteArray(S.NUM_ACTIONS, name="action")


def load(geometry=None, seed=None, time_limit: int = 200, privileged: bool = False) -> control.Environment:
    """Build the fake velcro env; ``geometry`` (optional float) fixes the strip's yaw in radians."""
    physics = FakeVelcroPhysics.from_xml_string(_XML.format(dt=repr(TIMESTEP)))
    task = FakeVelcroTask(random=seed, privileged=privileged, yaw=geometry)
    return control.Environment(physics, task, time_limit=time_limit * TIMESTEP, n_sub_steps=1)


def factory(seed, **kwargs) -> control.Environment:
    """A picklable ``dm_env_factory`` for ``make_env`` (module-level, so spawned workers can import it)."""
    return load(seed=seed, **kwargs)
