"""The velcro peeling task: discrete pulls, tactile observations, hooks broken as reward."""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Callable, Union

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from velcro_rl.envs import frames, microphone, spec
from velcro_rl.envs.geometry import Geometry, GeometryDistribution
from velcro_rl.envs.physics import VelcroPhysics

GeometrySource = Union[Geometry, GeometryDistribution, Callable[[np.random.Generator], Geometry]]


@dataclasses.dataclass(frozen=True)
class TaskParams:
    """How the task runs (defaults in brackets).

    Attributes:
      delta: length (m) of one primitive move [0.015]. With 1.5 cm moves geom-greedy peels the 0.72 m
        strip in 77-89 actions on average over the test cases (docs/baselines.md), 38-45 % of the 200-action
        budget (paper: 49.5-61.8 actions, 25-31 %).
      action_duration: simulated time (s) of one primitive [0.5 s, the paper's 15 samples at 30 Hz].
      num_samples: tactile samples per primitive [15].
      steps_per_sample: MuJoCo steps between tactile samples [7, i.e. a 4.76 ms MuJoCo step].
      strip_interval: MuJoCo steps per strip step [7, once per tactile sample; between strip steps
        the handle feels the strip's linearised wrench, see docs/simulator.md].
      max_actions: time limit in primitives; reaching it truncates with discount 1 [200].
      privileged: add the true peeling boundary to the observations [False].
      camera_size: side (pixels) of the fixed camera's RGB-D image added to the observations as
        ``rgbd`` [4, size, size] (vision-greedy); 0 = no camera [0].
      grasp_frame: express observations and action indices in the grasp-aligned frame, the world
        turned by the quarter turns that bring the palm's heading within 45 degrees of +x
        (``velcro_rl.envs.frames``). False: the world frame [False].
      microphone: add the action's synthetic sound as ``audio`` [num_samples of
        ``round(audio_sample_rate * action_duration)``], float32: each hook's release a short burst over
        room noise (``velcro_rl.envs.microphone``, docs/audio.md). It changes no other output [False].
      audio_sample_rate: the microphone's sample rate (Hz), 16,000 to 192,000 [16000].
      audio_noise: the microphone's room-noise RMS, in units of a release burst's mean amplitude [0.1].
    """

    delta: float = 0.015
    action_duration: float = 0.5
    num_samples: int = 15
    steps_per_sample: int = 7
    strip_interval: int = 7
    max_actions: int = 200
    privileged: bool = False
    camera_size: int = 0
    grasp_frame: bool = False
    microphone: bool = False
    audio_sample_rate: int = 16000
    audio_noise: float = 0.1

    def __post_init__(self):
        for name in ("delta", "action_duration"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"TaskParams.{name} must be a positive number, got {value!r}")
        if self.delta > 0.2:
            raise ValueError(f"TaskParams.delta must be at most 0.2 m, got {self.delta}")
        if (not isinstance(self.camera_size, (int, np.integer)) or isinstance(self.camera_size, bool)
                or not 0 <= self.camera_size <= 1024):
            raise ValueError(f"TaskParams.camera_size must be an integer in [0, 1024], got {self.camera_size!r}")
        for name in ("num_samples", "steps_per_sample", "strip_interval", "max_actions"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"TaskParams.{name} must be a positive integer, got {value!r}")
        for name in ("privileged", "grasp_frame", "microphone"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TaskParams.{name} must be a bool, got {getattr(self, name)!r}")
        rate = self.audio_sample_rate
        if (not isinstance(rate, (int, np.integer)) or isinstance(rate, bool)
                or not microphone.MIN_SAMPLE_RATE <= rate <= microphone.MAX_SAMPLE_RATE):
            raise ValueError(f"TaskParams.audio_sample_rate must be an integer in [{microphone.MIN_SAMPLE_RATE}, "
                             f"{microphone.MAX_SAMPLE_RATE}] Hz, got {rate!r}")
        noise = self.audio_noise
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not math.isfinite(noise) or noise < 0:
            raise ValueError(f"TaskParams.audio_noise must be a finite number >= 0, got {noise!r}")
        if self.grasp_frame and self.camera_size:
            raise ValueError("TaskParams: grasp_frame does not turn the camera image; use one or the other")
        if self.timestep > 0.02:
            raise ValueError(
                f"TaskParams: action_duration / (num_samples * steps_per_sample) = {self.timestep:.4f} s "
                "exceeds the 0.02 s MuJoCo step limit; raise num_samples or steps_per_sample")

    @property
    def steps_per_action(self) -> int:
        return self.num_samples * self.steps_per_sample

    @property
    def timestep(self) -> float:
        return self.action_duration / self.steps_per_action


class VelcroPeel(base.Task):
    """Peel the strip off with +-delta moves along world x, y, z.

    Observations (``velcro_rl.envs.spec``): ``tactile`` [num_samples, 12], ``position`` [6],
    ``status`` [4] (success, lost hold and diverged flags, peeled fraction), with
    ``privileged`` the boundary point, normal and direction, and with ``microphone`` the action's
    sound ``audio`` (:mod:`velcro_rl.envs.microphone`). Reward: hooks broken during the action.
    Success (all hooks broken), a lost hold and a diverged simulation end the episode with discount
    0 (:attr:`outcome` says which); ``max_actions`` truncates it with discount 1.
    """

    def __init__(self, geometry: GeometrySource, params: TaskParams = TaskParams(), seed=None):
        super().__init__(random=np.random.RandomState(0))  # unused: geometry draws use self._rng
        if isinstance(geometry, Geometry):
            self._sample = lambda rng: geometry
        elif isinstance(geometry, GeometryDistribution):
            self._sample = geometry.sample
        elif callable(geometry):
            self._sample = geometry
        else:
            raise ValueError(f"geometry must be a Geometry, a GeometryDistribution or a callable, got {geometry!r}")
        self.params = params
        self.microphone = (microphone.Microphone(params.audio_sample_rate, params.action_duration, params.audio_noise)
                           if params.microphone else None)
        """The :class:`~velcro_rl.envs.microphone.Microphone` (None without ``microphone``)."""
        self._audio = self.microphone.silence() if self.microphone is not None else None
        self.reseed(seed)
        self.geometry: Geometry | None = None
        self.outcome = spec.Outcome.RUNNING
        self._actions = 0
        self._reward = 0.0
        self._tactile = np.zeros((params.num_samples, spec.TACTILE_CHANNELS))
        self._observers: list = []
        self.frame_turns = 0
        """Quarter turns from the world to the observation frame this episode (0 unless ``grasp_frame``)."""

    def reseed(self, seed=None) -> None:
        """Restart the geometry draws from ``seed`` (None: fresh OS entropy); the next reset uses it."""
        # A seed sequence of its own, so no training seed reproduces a test set's stream.
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]) if seed is not None else None)
        if self.microphone is not None:  # its own stream: the sound changes no geometry draw
            self.microphone.reseed(seed)

    # -------------------------------------------------------------------------------- observers
    def add_observer(self, observer) -> None:
        """Call ``observer(physics, task)`` after each reset and after each primitive move (e.g. a
        :class:`velcro_rl.evaluation.video.EpisodeVideo`). Observers must not change the physics."""
        self._observers.append(observer)

    @property
    def tactile(self) -> np.ndarray:
        """The last move's tactile samples ``[num_samples, 12]``, world frame (a copy)."""
        return self._tactile.copy()

    def _notify(self, physics) -> None:
        for observer in self._observers:
            observer(physics, self)

    # -------------------------------------------------------------------------------- episode
    def initialize_episode(self, physics: VelcroPhysics) -> None:
        self.geometry = self._sample(self._rng)
        physics.set_geometry(self.geometry)
        physics.grasp()
        self.outcome = spec.Outcome.RUNNING
        self._actions = 0
        self._reward = 0.0
        self._tactile = np.zeros((self.params.num_samples, spec.TACTILE_CHANNELS))
        if self.microphone is not None:
            self._audio = self.microphone.start()
        if not physics.holding():
            raise RuntimeError(f"the gripper failed to grasp the tab for {self.geometry}")
        self.frame_turns = frames.heading_turns(physics.palm_heading()) if self.params.grasp_frame else 0
        self._notify(physics)

    def before_step(self, action, physics: VelcroPhysics) -> None:
        value = np.asarray(action).reshape(-1)
        if value.size != 1 or value[0] != int(value[0]) or not 0 <= int(value[0]) < spec.NUM_ACTIONS:
            raise ValueError(f"action must be an integer in [0, {spec.NUM_ACTIONS}), got {action!r}")
        direction = np.asarray(spec.ACTION_DIRECTIONS[frames.world_action(int(value[0]), self.frame_turns)])
        physics.begin_move(self.params.delta * direction, self.params.steps_per_action)

    def after_step(self, physics: VelcroPhysics) -> None:
        self._actions += 1
        self._reward = float(physics.hooks_broken_in_move())
        samples = np.zeros((self.params.num_samples, spec.TACTILE_CHANNELS))
        recorded = np.asarray(physics.tactile_samples[: self.params.num_samples]).reshape(-1, spec.TACTILE_CHANNELS)
        samples[: len(recorded)] = recorded  # zero-padded when the move stopped early
        self._tactile = np.nan_to_num(samples, nan=0.0, posinf=0.0, neginf=0.0)
        if self.microphone is not None:
            self._audio = self.microphone.record(physics.hook_breaks, self.params.timestep, self.params.strip_interval)
        if physics.diverged:
            self.outcome = spec.Outcome.DIVERGED
        elif not physics.hooks_attached().any():
            self.outcome = spec.Outcome.SUCCESS
        elif not physics.holding():
            self.outcome = spec.Outcome.LOST_HOLD
        elif self._actions >= self.params.max_actions:
            self.outcome = spec.Outcome.TIME_LIMIT
        self._notify(physics)

    # -------------------------------------------------------------------------------- specs
    def action_spec(self, physics):
        return specs.DiscreteArray(spec.NUM_ACTIONS, dtype=np.int64, name="action")

    def observation_spec(self, physics):
        obs = collections.OrderedDict()
        obs[spec.TACTILE] = specs.Array((self.params.num_samples, spec.TACTILE_CHANNELS), np.float64, spec.TACTILE)
        obs[spec.POSITION] = specs.Array((6,), np.float64, spec.POSITION)
        obs[spec.STATUS] = specs.Array((4,), np.float64, spec.STATUS)
        if self.params.privileged:
            for key in spec.PRIVILEGED_KEYS:
                obs[key] = specs.Array((3,), np.float64, key)
        if self.params.camera_size:
            size = int(self.params.camera_size)
            obs[spec.RGBD] = specs.Array((4, size, size), np.float32, spec.RGBD)
        if self.microphone is not None:
            obs[spec.AUDIO] = specs.Array((self.microphone.num_samples,), np.float32, spec.AUDIO)
        return obs

    # -------------------------------------------------------------------------------- outputs
    def get_observation(self, physics: VelcroPhysics):
        obs = collections.OrderedDict()
        obs[spec.TACTILE] = frames.tactile_to_frame(self._tactile, self.frame_turns)
        obs[spec.POSITION] = frames.pose_to_frame(np.nan_to_num(physics.gripper_pose()), self.frame_turns)
        status = np.zeros(4)
        status[spec.STATUS_SUCCESS] = self.outcome == spec.Outcome.SUCCESS
        status[spec.STATUS_LOST_HOLD] = self.outcome == spec.Outcome.LOST_HOLD
        status[spec.STATUS_DIVERGED] = self.outcome == spec.Outcome.DIVERGED
        status[spec.STATUS_PEELED] = physics.peeled_fraction()
        obs[spec.STATUS] = status
        if self.params.privileged:
            point, normal, direction = physics.peeling_boundary()
            obs[spec.BOUNDARY_POINT] = frames.to_frame(point, self.frame_turns)
            obs[spec.BOUNDARY_NORMAL] = frames.to_frame(normal, self.frame_turns)
            obs[spec.BOUNDARY_DIRECTION] = frames.to_frame(direction, self.frame_turns)
        if self.params.camera_size:
            obs[spec.RGBD] = physics.rgbd(int(self.params.camera_size))
        if self.microphone is not None:
            obs[spec.AUDIO] = self._audio.copy()
        return obs

    def get_reward(self, physics) -> float:
        return self._reward

    def get_termination(self, physics):
        if self.outcome in (spec.Outcome.SUCCESS, spec.Outcome.LOST_HOLD, spec.Outcome.DIVERGED):
            return 0.0
        if self.outcome == spec.Outcome.TIME_LIMIT:
            return 1.0
        return None


def make_environment(geometry: GeometrySource, task_params: TaskParams, model_params, seed=None) -> control.Environment:
    """A ``dm_control`` environment for ``geometry`` (fixed, or drawn per episode)."""
    model_params = dataclasses.replace(model_params, timestep=task_params.timestep)
    initial = geometry if isinstance(geometry, Geometry) else Geometry()
    physics = VelcroPhysics.create(initial, model_params, substeps=task_params.steps_per_sample,
                                   strip_interval=task_params.strip_interval)
    task = VelcroPeel(geometry, task_params, seed=seed)
    return control.Environment(physics, task, n_sub_steps=task_params.steps_per_action)
