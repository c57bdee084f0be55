"""Crash-safe checkpoints in a run directory.

Layout::

    <run_dir>/checkpoints/
        LATEST                  name of the newest complete checkpoint (replaced atomically)
        step_000000012345/
            state.pt            torch.save'd dict (networks, optimiser, counters, RNG, config, ...)
            replay/             optional extra payloads written by callbacks (e.g. the replay buffer)
            manifest.json       step, sha256 and size of state.pt, extras and the size of each of their files

A checkpoint is first written into a hidden temporary directory, flushed to disk, then renamed
into place (``os.replace``) and only then published in ``LATEST`` (temp file + ``os.replace``).
A process killed at any moment therefore leaves the previous checkpoint intact; a half-written
one is an ignored ``.tmp-*`` directory. Loading verifies the manifest (state.pt's size and checksum,
every extra file's size) and raises :class:`CheckpointError` naming the offending file and what is
wrong with it, and the newest older checkpoint that is intact; ``fallback=True`` uses that one instead.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import random
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

CHECKPOINT_DIR = "checkpoints"
LATEST = "LATEST"
STATE_FILE = "state.pt"
MANIFEST = "manifest.json"
FORMAT_VERSION = 1

log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or corrupt."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def checkpoint_root(run_dir: str | os.PathLike) -> Path:
    """``<run_dir>/checkpoints``."""
    return Path(run_dir) / CHECKPOINT_DIR


def _step_name(step: int) -> str:
    return f"step_{int(step):012d}"


def save_checkpoint(
    run_dir: str | os.PathLike,
    step: int,
    state: Mapping[str, Any],
    extras: Mapping[str, Callable[[Path], None]] | None = None,
    keep: int = 2,
) -> Path:
    """Atomically write a checkpoint and publish it as the latest one.

    Args:
        run_dir: the run directory (checkpoints go to ``<run_dir>/checkpoints``).
        step: the step counter identifying the checkpoint.
        state: picklable dict saved with ``torch.save``.
        extras: ``name -> writer``; each writer is called with ``<tmp_ckpt>/<name>`` (a path that
            does not exist yet) and must create it (file or directory), e.g. ``replay.dumps``.
        keep: number of complete checkpoints to keep (older ones are deleted after publishing).

    Returns:
        The directory of the new checkpoint.
    """
    root = checkpoint_root(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    name = _step_name(step)
    tmp = root / f".tmp-{name}-{os.getpid()}-{time.monotonic_ns()}"
    tmp.mkdir()
    try:
        state_path = tmp / STATE_FILE
        with open(state_path, "wb") as f:
            torch.save(dict(state), f)
            f.flush()
            os.fsync(f.fileno())
        for key, writer in (extras or {}).items():
            writer(tmp / key)
        manifest = {
            "format": FORMAT_VERSION,
            "step": int(step),
            "state_sha256": _sha256(state_path),
            "state_bytes": state_path.stat().st_size,
            "extras": sorted((extras or {}).keys()),
            "files": _extra_file_sizes(tmp, (extras or {}).keys()),
            "time": time.time(),
        }
        with open(tmp / MANIFEST, "w") as f:
            json.dump(manifest, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        final = root / name
        if final.exists():  # same step saved twice (e.g. final save right after a periodic one)
            shutil.rmtree(final)
        os.replace(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(root / LATEST, name + "\n")
    _prune(root, keep=keep, protect=name)
    return final


def _extra_file_sizes(ckpt: Path, names) -> dict[str, int]:
    """``{relative path: bytes}`` of every file the extras wrote (a truncated copy is caught by size)."""
    sizes = {}
    for name in names:
        top = ckpt / name
        paths = [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file())
        for p in paths:
            sizes[str(p.relative_to(ckpt))] = p.stat().st_size
    return sizes


def _complete_checkpoints(root: Path) -> list[Path]:
    dirs = [p for p in root.glob("step_*") if p.is_dir() and (p / MANIFEST).is_file()]
    return sorted(dirs, key=lambda p: p.name)


def _prune(root: Path, keep: int, protect: str) -> None:
    for stale in root.glob(".tmp-*"):
        # Leftovers of killed saves from other (dead) processes.
        if f"-{os.getpid()}-" not in stale.name:
            shutil.rmtree(stale, ignore_errors=True)
    complete = _complete_checkpoints(root)
    for old in complete[: max(0, len(complete) - max(1, keep))]:
        if old.name != protect:
            shutil.rmtree(old, ignore_errors=True)


def latest_checkpoint(path: str | os.PathLike) -> Path | None:
    """Newest complete checkpoint for a run directory, a checkpoints folder or a checkpoint.

    Returns ``None`` when there is none. ``LATEST`` is trusted when it names an existing
    checkpoint; otherwise the newest complete ``step_*`` directory is used.
    """
    path = Path(path)
    if (path / MANIFEST).is_file() or (path / STATE_FILE).is_file():
        return path
    root = path if (path / LATEST).exists() or path.name == CHECKPOINT_DIR else checkpoint_root(path)
    if not root.is_dir():
        return None
    pointer = root / LATEST
    if pointer.is_file():
        candidate = root / pointer.read_text().strip()
        if (candidate / MANIFEST).is_file():
            return candidate
    complete = _complete_checkpoints(root)
    return complete[-1] if complete else None


def verify_checkpoint(ckpt: str | os.PathLike) -> None:
    """Check one checkpoint directory against its manifest without unpickling it.

    Raises:
        CheckpointError: naming the file and the problem (missing, truncated, checksum mismatch).
    """
    ckpt = Path(ckpt)
    state_path = ckpt / STATE_FILE
    if not state_path.is_file():
        raise CheckpointError(f"checkpoint {os.fspath(ckpt)!r} has no {STATE_FILE}")
    manifest_path = ckpt / MANIFEST
    if not manifest_path.is_file():
        return  # hand-made or pre-manifest checkpoint: only unpickling can tell
    try:
        manifest = json.loads(manifest_path.read_text())
    except ValueError as err:
        raise CheckpointError(f"corrupt manifest {os.fspath(manifest_path)!r}: {err}") from err
    size, want = state_path.stat().st_size, manifest.get("state_bytes")
    if want is not None and size != want:
        raise CheckpointError(f"checkpoint file {os.fspath(state_path)!r} is truncated or corrupt: {size} bytes, "
                              f"the manifest recorded {want}")
    digest = _sha256(state_path)
    if digest != manifest.get("state_sha256"):
        raise CheckpointError(
            f"checkpoint file {os.fspath(state_path)!r} is corrupt: sha256 {digest[:12]}... does not "
            f"match the manifest ({str(manifest.get('state_sha256'))[:12]}...)"
        )
    for extra in manifest.get("extras", []):
        if not (ckpt / extra).exists():
            raise CheckpointError(f"checkpoint {os.fspath(ckpt)!r} is missing {extra!r}")
    for rel, want in (manifest.get("files") or {}).items():
        path = ckpt / rel
        if not path.is_file():
            raise CheckpointError(f"checkpoint file {os.fspath(path)!r} is missing")
        if path.stat().st_size != want:
            raise CheckpointError(f"checkpoint file {os.fspath(path)!r} is truncated or corrupt: "
                                  f"{path.stat().st_size} bytes, the manifest recorded {want}")


def _read_state(ckpt: Path, map_location) -> dict:
    verify_checkpoint(ckpt)
    state_path = ckpt / STATE_FILE
    try:
        # Our own file: it holds numpy / python RNG states, so it is not weights-only.
        state = torch.load(state_path, map_location=map_location, weights_only=False)
    except Exception as err:  # noqa: BLE001 - re-raised with context
        raise CheckpointError(f"cannot read checkpoint {os.fspath(state_path)!r}: {err}") from err
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {os.fspath(state_path)!r} does not hold a dict")
    return state


def _older_checkpoints(ckpt: Path) -> list[Path]:
    """The complete checkpoints of the same run older than ``ckpt``, newest first."""
    root = ckpt.parent
    return [p for p in reversed(_complete_checkpoints(root)) if p.name < ckpt.name]


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu",
                    fallback: bool = False) -> tuple[dict, Path]:
    """Load the newest checkpoint under ``path`` (run dir, checkpoints dir or checkpoint dir).

    Args:
        path: a run directory, its ``checkpoints`` folder or one checkpoint directory.
        map_location: passed to ``torch.load``.
        fallback: if the newest checkpoint is corrupt, use the newest older one that is intact
            (with a warning naming what was skipped). Without it the error names the intact older
            checkpoint to resume from instead.

    Returns:
        ``(state, checkpoint_dir)``; extras are read by the caller from ``checkpoint_dir / name``.

    Raises:
        CheckpointError: no checkpoint, a missing file, a truncated file, a checksum mismatch or an
            unreadable file (the message names the file).
    """
    ckpt = latest_checkpoint(path)
    if ckpt is None:
        raise CheckpointError(f"no checkpoint found under {os.fspath(path)!r}")
    try:
        return _read_state(ckpt, map_location), ckpt
    except CheckpointError as err:
        first_error = err
    for older in _older_checkpoints(ckpt):
        try:
            state = _read_state(older, map_location)
        except CheckpointError as err:
            log.warning("older checkpoint is unusable too: %s", err)
            continue
        if fallback:
            log.warning("%s; using the older checkpoint %s instead", first_error, older)
            return state, older
        raise CheckpointError(
            f"{first_error}. The older checkpoint {os.fspath(older)!r} is intact: resume from it with "
            f"resume={os.fspath(older)} (or add resume_fallback=true), or delete {os.fspath(ckpt)!r}"
        ) from first_error
    raise first_error


def capture_rng_state() -> dict[str, Any]:
    """RNG states of python's ``random``, numpy's global generator and torch (CPU, CUDA)."""
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
