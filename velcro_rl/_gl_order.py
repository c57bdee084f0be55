"""Load triton's LLVM before Mesa's, so ``MUJOCO_GL=egl`` and torch can share a process.

With ``MUJOCO_GL=egl`` on a machine without a GPU, importing ``dm_control.mujoco`` loads Mesa's
libEGL, whose software rasteriser (llvmpipe) links its own LLVM. torch's CUDA wheels ship triton,
whose extension ``triton._C.libtriton`` bundles a different LLVM; ``tensordict`` and ``torchrl``
import it (through ``torch._dynamo``). Loaded *after* Mesa's LLVM, libtriton's initialisers bind to
Mesa's LLVM symbols and the process dies with a segmentation fault (measured: exit 139 for
``import dm_control.mujoco, tensordict`` under egl; the reverse order works and renders).

:func:`load_triton_first` loads libtriton before anything loads libEGL. ``velcro_rl`` calls it on
import, so ``import velcro_rl...`` before ``dm_control`` is enough; a script that imports
``dm_control`` first under egl must import ``velcro_rl`` (or ``tensordict``) before it.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

_MESA_BACKENDS = ("egl", "osmesa")


def load_triton_first() -> bool:
    """Import ``triton._C.libtriton`` if a Mesa GL backend is selected and triton is installed.

    Returns True if it was loaded here. A no-op without ``MUJOCO_GL`` in (egl, osmesa), without
    triton, or when ``dm_control.mujoco`` is already imported (too late to change the order).
    """
    if os.environ.get("MUJOCO_GL", "").lower() not in _MESA_BACKENDS:
        return False
    if "triton._C.libtriton" in sys.modules or "dm_control.mujoco" in sys.modules:
        return False
    try:
        if importlib.util.find_spec("triton") is None:
            return False
        importlib.import_module("triton._C.libtriton")
    except Exception:  # noqa: BLE001 - a broken triton install must not break the simulator
        return False
    return True
