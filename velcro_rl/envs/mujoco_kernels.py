"""Compiled inner loops of :class:`velcro_rl.envs.physics.VelcroPhysics` (numba).

Between two strip steps the physics runs several MuJoCo steps, and before each one it sets the
servo targets and applies the strip's linearised pull to the handle. In Python that bookkeeping cost
about as much as a quarter of ``mj_step`` itself; here the whole run of steps is one compiled loop
that calls MuJoCo's C library directly (the same ``libmujoco`` the ``mujoco`` bindings use, on the
same ``mjModel``/``mjData`` pointers).

The functions that hand raw pointers to MuJoCo have explicit signatures (C-contiguous float64
arrays), so an array of another dtype or layout raises a TypeError instead of being misread.

Limitation: MuJoCo's fatal errors (``mju_error``, e.g. an exhausted arena) are turned into
``mujoco.FatalError`` only around calls made through the Python bindings; inside the compiled loop
MuJoCo's default handler prints the message and exits the process. This scene's arena is far larger
than it needs, and blown-up states are MuJoCo warnings (caught as divergence), not errors.
"""

from __future__ import annotations

import ctypes
import glob
import os

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types

_JIT = dict(cache=True, nogil=True, error_model="numpy")


def _load_mujoco_library() -> None:
    """Makes the symbols of MuJoCo's shared library (shipped beside the Python bindings in the
    ``mujoco`` package) known to numba's linker, so compiled code can call them and still be cached.
    Only a library of the bindings' own version is taken (a stale one beside it is skipped)."""
    folder = os.path.dirname(mujoco.__file__)
    wanted = mujoco.mj_versionString()
    candidates = [path for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
                  for path in sorted(glob.glob(os.path.join(folder, pattern)))]
    for path in candidates:
        version_string = ctypes.CDLL(path).mj_versionString
        version_string.restype = ctypes.c_char_p
        if version_string().decode() == wanted:
            llvm.load_library_permanently(path)
            return
    raise ImportError(f"velcro_rl needs MuJoCo {wanted}'s shared library beside its Python bindings in {folder}; "
                      f"found {[os.path.basename(p) for p in candidates] or 'none'}")


_load_mujoco_library()
_pointers2 = types.void(types.voidptr, types.voidptr)
_pointers3 = types.void(types.voidptr, types.voidptr, types.voidptr)
_mj_step = types.ExternalFunction("mj_step", _pointers2)  # (const mjModel*, mjData*)
_mju_subQuat = types.ExternalFunction("mju_subQuat", _pointers3)  # (res[3], qa[4], qb[4])
_mju_rotVecQuat = types.ExternalFunction("mju_rotVecQuat", _pointers3)  # (res[3], vec[3], quat[4])
_mju_quat2Mat = types.ExternalFunction("mju_quat2Mat", _pointers2)  # (res[9], quat[4])


_VECTOR = types.float64[::1]
_MATRIX = types.float64[:, ::1]


@njit(types.void(_VECTOR, types.int64, _VECTOR, _VECTOR, _VECTOR), **_JIT)
def handle_motion(qpos, handle_qpos, origin, origin_quat, out):
    """Writes into ``out`` [6] the handle's rigid motion since (``origin``, ``origin_quat``): the
    translation of its free joint and its rotation vector in the world frame."""
    for c in range(3):
        out[c] = qpos[handle_qpos + c] - origin[c]
    body_rotation = np.empty(3)
    world_rotation = np.empty(3)
    quat = qpos[handle_qpos + 3:handle_qpos + 7]
    _mju_subQuat(body_rotation.ctypes.data, quat.ctypes.data, origin_quat.ctypes.data)
    _mju_rotVecQuat(world_rotation.ctypes.data, body_rotation.ctypes.data, origin_quat.ctypes.data)
    for c in range(3):
        out[3 + c] = world_rotation[c]


@njit(types.void(types.int64, types.int64, types.int64, types.int64, _MATRIX, _VECTOR, types.int64[::1], _VECTOR,
                 types.int64, _VECTOR, _VECTOR, _VECTOR, _MATRIX, _VECTOR), **_JIT)
def advance(model, data, steps, first_step, trajectory, ctrl, servo_ids, qpos, handle_qpos, origin, origin_quat,
            wrench, stiffness, xfrc):
    """Runs ``steps`` MuJoCo steps (``model``/``data``: ``mjModel*``/``mjData*`` addresses).

    Before step ``s`` the servo targets ``ctrl[servo_ids]`` become row ``first_step + s`` of
    ``trajectory`` (its last row once past the end; nothing if it is empty), and the handle's
    applied wrench ``xfrc`` [6] becomes ``wrench - stiffness @ motion``, ``motion`` being the
    handle's rigid motion since (``origin``, ``origin_quat``). ``ctrl``, ``qpos`` and ``xfrc`` are
    views of the same ``mjData``.
    """
    motion = np.empty(6)
    last = trajectory.shape[0] - 1
    for s in range(steps):
        k = min(first_step + s, last)
        if k >= 0:
            for c in range(3):
                ctrl[servo_ids[c]] = trajectory[k, c]
        handle_motion(qpos, handle_qpos, origin, origin_quat, motion)
        for i in range(6):
            force = wrench[i]
            for j in range(6):
                force -= stiffness[i, j] * motion[j]
            xfrc[i] = force
        _mj_step(model, data)


@njit(types.void(_MATRIX, _VECTOR, types.float64, _VECTOR), **_JIT)
def coupling_damping(stiffness, quat, dt, out):
    """Writes into ``out`` [6] a diagonal bound of ``dt * K`` for the handle's free-joint dofs (world
    translation, body-frame rotation): Gershgorin row sums of ``T^T K T``, ``T = diag(I, R(quat))``,
    ``K`` the 6x6 coupling stiffness in world coordinates (see ``VelcroPhysics._set_coupling_damping``)."""
    rotation = np.empty(9)
    _mju_quat2Mat(rotation.ctypes.data, quat.ctypes.data)
    transform = np.zeros((6, 6))
    for c in range(3):
        transform[c, c] = 1.0
        for j in range(3):
            transform[3 + c, 3 + j] = rotation[3 * c + j]
    for i in range(6):
        total = 0.0
        for j in range(6):
            value = 0.0  # (T^T K T)[i, j]
            for a in range(6):
                if transform[a, i] == 0.0:
                    continue
                for b in range(6):
                    value += transform[a, i] * stiffness[a, b] * transform[b, j]
            total += abs(value)
        out[i] = dt * total
