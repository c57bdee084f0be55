"""The Gymnasium adapter on the real simulator: env_checker, an episode, seeding, rendering, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import velcro_rl.gym as vg
from velcro_rl.envs import names


def test_every_named_environment_is_registered_and_passes_check_env():
    assert vg.IDS == [vg.env_id(n) for n in names()] and "velcro_rl/VelcroPeel-case1-v0" in vg.IDS
    for id_ in vg.IDS:
        env = gym.make(id_)
        try:
            check_env(env.unwrapped, skip_render_check=True)
        finally:
            env.close()


def test_random_episode_ends_with_a_consistent_outcome():
    env = gym.make("velcro_rl/VelcroPeel-case2-v0", max_actions=30)
    obs, info = env.reset(seed=5)
    assert obs["tactile"].shape == (15, 12) and obs["position"].shape == (6,) and info["outcome"] == "running"
    rng, steps, hooks = np.random.default_rng(0), 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(6)))
        assert env.observation_space.contains(obs) and reward >= 0
        steps, hooks = steps + 1, hooks + reward
        if terminated or truncated:
            break
    assert steps <= 30 and info["outcome"] in ("success", "lost_hold", "diverged", "time_limit")
    assert truncated == (info["outcome"] == "time_limit") and terminated != truncated
    assert hooks == pytest.approx(round(216 * info["peeled"]))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.close()


def test_seed_gives_the_same_geometry_and_moves_are_deterministic():
    a, b = gym.make("velcro_rl/VelcroPeel-train-v0"), gym.make("velcro_rl/VelcroPeel-train-v0")
    _, ia = a.reset(seed=11)
    _, ib = b.reset(seed=11)
    assert ia["geometry"] == ib["geometry"]
    _, ic = b.reset(seed=12)
    assert ic["geometry"] != ia["geometry"]
    _, ib = b.reset(seed=11)
    for action in (4, 0, 4):
        oa, ra, *_ = a.step(action)
        ob, rb, *_ = b.step(action)
        assert ra == rb and np.array_equal(oa["tactile"], ob["tactile"])
    a.close()
    b.close()


def test_render_returns_an_image_and_bad_input_is_refused():
    env = gym.make("velcro_rl/VelcroPeel-case1-v0", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 5
    with pytest.raises(ValueError, match="integer"):
        env.unwrapped.step(7)
    env.close()
    with pytest.raises(ValueError, match="unknown environment"):
        vg.VelcroPeelEnv("case9")
    with pytest.raises(ValueError, match="render_mode"):
        vg.VelcroPeelEnv("case1", render_mode="human")
