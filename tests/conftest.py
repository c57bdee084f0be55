"""Shared pytest fixtures (add fixtures here; do not remove other people's)."""

from __future__ import annotations

import ctypes.util
import functools
import os

import pytest

# A bare `pytest` (not through scripts/run.sh) on a headless machine: dm_control's default GL
# backend needs a display and the rendering tests abort the process. Same rule as scripts/run.sh:
# Mesa's software EGL wherever an EGL library exists and the user chose no backend.
if not os.environ.get("MUJOCO_GL") and ctypes.util.find_library("EGL"):
    os.environ["MUJOCO_GL"] = "egl"

import velcro_rl  # noqa: E402,F401 - first: under MUJOCO_GL=egl it loads triton before dm_control loads Mesa

pytest_plugins = ["strict_skips"]  # VELCRO_STRICT_SKIPS=1 (CI): a skipped test fails the run


@pytest.fixture
def fake_velcro_factory():
    """``factory(time_limit=200, privileged=False) -> dm_env_factory`` for ``make_env`` on the fake velcro env.

    The returned ``dm_env_factory(seed)`` is a picklable ``functools.partial`` (works in ParallelEnv workers).
    """
    import fake_velcro

    def build(time_limit: int = 200, privileged: bool = False):
        return functools.partial(fake_velcro.factory, time_limit=time_limit, privileged=privileged)

    return build


@pytest.fixture(autouse=True, scope="session")
def single_torch_thread():
    """Two shared cores: one intra-op thread keeps small LSTM steps fast (TORCHRL_NOTES)."""
    import torch

    torch.set_num_threads(1)
    yield
