"""A tiny memory task that the recurrent agent solves and the reactive one cannot.

``CueTask`` is a genuine dm_control ``control.Environment`` with the velcro observation spec: at the
reset observation ``position[0]`` shows a random cue (+1 or -1); every later observation is all
zeros. The episode lasts ``LENGTH`` decisions; only the last one is rewarded: 1 if the action index
equals the cue's target (0 for +1, 1 for -1), and it ends with discount 0. A memoryless policy sees
the same (zero) observation at the last step whatever the cue, so its best success rate is 50 %;
a recurrent policy can carry the cue and reach 100 %. Training goes through the full app pipeline
(``velcro_rl.train.Trainer``: make_env, Collector, sequence replay, double DQN, validation).
"""

from __future__ import annotations

import collections
import time

import numpy as np
import pytest
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from velcro_rl.envs import spec as S

LENGTH = 3
N_SAMPLES = 15
_XML = """<mujoco model="cue"><option timestep="0.01"/><worldbody>
<body name="b"><joint name="j" type="slide" axis="1 0 0"/><geom type="sphere" size="0.01" mass="1"/></body>
</worldbody></mujoco>"""


class CueTask(base.Task):
    """Remember a cue shown only at the first observation; answer at the last decision."""

    delta = 0.06

    def initialize_episode(self, physics):
        self._cue = 1.0 if self.random.uniform() < 0.5 else -1.0
        self._t = 0
        self._reward = 0.0

    def before_step(self, action, physics):
        a = int(np.asarray(action).reshape(-1)[0])
        self._t += 1
        target = 0 if self._cue > 0 else 1
        self._reward = float(self._t == LENGTH and a == target)

    def get_observation(self, physics):
        obs = collections.OrderedDict()
        obs[S.TACTILE] = np.zeros((N_SAMPLES, S.TACTILE_CHANNELS))
        pos = np.zeros(6)
        if self._t == 0:
            pos[0] = self._cue
            pos[1] = 1.0
        obs[S.POSITION] = pos
        status = np.zeros(4)
        if self._t == LENGTH:
            status[S.STATUS_SUCCESS] = self._reward
            status[S.STATUS_PEELED] = self._reward
        obs[S.STATUS] = status
        return obs

    def observation_spec(self, physics):
        out = collections.OrderedDict()
        out[S.TACTILE] = specs.Array((N_SAMPLES, S.TACTILE_CHANNELS), np.float64, name=S.TACTILE)
        out[S.POSITION] = specs.Array((6,), np.float64, name=S.POSITION)
        out[S.STATUS] = specs.Array((4,), np.float64, name=S.STATUS)
        return out

    def action_spec(self, physics):
        return specs.DiscreteArray(S.NUM_ACTIONS, name="action")

    def get_reward(self, physics):
        return self._reward

    def get_termination(self, physics):
        return 0.0 if self._t >= LENGTH else None


def cue_load(name_or_geometry=None, seed=None, **_):
    """``velcro_rl.envs.load``-shaped loader of the cue task."""
    physics = mujoco.Physics.from_xml_string(_XML)
    return control.Environment(physics, CueTask(random=seed), time_limit=float("inf"))


def _cfg(agent: str, seed: int = 0) -> dict:
    return {
        "seed": seed,
        "env": {"name": "cue", "tau": 1, "obs": "no_force", "normalize": False},
        "agent": {
            "name": agent,
            "qnet": {"use_tactile": False, "recurrent": agent != "reactive", "mlp_hidden": [32, 32],
                     "lstm_hidden": 32},
        },
        "exploration": {"schedule": "linear", "eps_init": 1.0, "eps_end": 0.05, "annealing_frames": 900},
        "loss": {"gamma": 0.9, "target_update": "soft", "soft_tau": 0.05},
        "replay": {"batch_size": 32, "slice_len": LENGTH, "capacity": 5000},
        "optim": {"name": "adam", "lr": 3e-3},
        "train": {"total_frames": 1500, "frames_per_batch": 30, "learning_starts": 150, "updates_per_batch": 2,
                  "max_minutes": 3.0, "progress": False},
        "eval": {"every_frames": 0, "episodes": 40, "seed": 5000},
        "checkpoint": {"every_frames": 0, "every_minutes": None, "save_replay": False},
        "logger": {"backend": "none"},
    }


def test_cue_env_conforms():
    env = cue_load(seed=3)
    ts = env.reset()
    assert abs(ts.observation[S.POSITION][0]) == 1.0
    for _ in range(LENGTH - 1):
        ts = env.step(0)
        assert not ts.last() and not np.any(ts.observation[S.POSITION])
    ts = env.step(0)
    assert ts.last() and ts.discount == 0.0


@pytest.mark.timeout(400)
def test_recurrent_solves_reactive_cannot(tmp_path):
    from velcro_rl.train import train

    t0 = time.monotonic()
    rec = train(_cfg("singlestep"), run_dir=tmp_path / "rec", loader=cue_load)
    t_rec = time.monotonic() - t0
    react = train(_cfg("reactive"), run_dir=tmp_path / "react", loader=cue_load)
    rec_eta, react_eta = rec["last_eval"]["eta"], react["last_eval"]["eta"]
    print(f"memory task: recurrent eta={rec_eta:.2f} ({t_rec:.1f}s), reactive eta={react_eta:.2f}")
    assert rec_eta >= 0.9, rec["last_eval"]
    assert react_eta <= 0.75, react["last_eval"]
