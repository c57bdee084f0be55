"""Sliced-trajectory replay for recurrent Q-learning: whole episodes in, ``[B, T]`` slices out.

Data path: the collector's flat transitions (each carrying ``("collector", "traj_ids")``) are
*staged* per trajectory until the episode ends (``("next", "done")``), then written to the storage
as one contiguous block with a fresh, never reused episode id (``("replay", "episode")``). A
``SliceSampler`` over that id draws ``slice_len`` consecutive decisions of one episode
(``strict_length=True``), so a slice never crosses episodes, even with several envs interleaved in a
batch, episodes cut across collector batches, or trajectory ids restarted by a resumed collector.
``sample()`` reshapes the sampler's flat ``[B * T]`` output to ``[B, T]``.

Short episodes: an episode of ``n < slice_len`` decisions (e.g. the hold lost after two moves) is
right-padded with ``slice_len - n`` zero steps whose ``"valid"`` entry is False; the loss ignores
them and bootstraps the last real step from its own ``("next", obs)``. Without padding,
``strict_length`` would silently drop such episodes and the agent would never learn their terminal
penalty (the authors' code has a similar bug). Set ``pad_short=False`` to drop them instead.

Sampling is uniform over stored episodes, then uniform over slice starts inside the episode
(torchrl's ``SliceSampler``); transitions of short episodes are thus seen more often per step.

Staging delays the data of an episode until it ends (at most the 200-decision limit here); a
trajectory that has staged more than ``max_staged_steps`` decisions is written out as a segment and
continues as a new segment. Stored recurrent states and ``is_init`` are returned untouched (the
sampler's ``init_key`` / ``truncated_key`` rewriting is disabled).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSliceSampler, SliceSampler

TRAJ_KEY = ("collector", "traj_ids")
"""Input key grouping transitions into trajectories (set by TorchRL collectors)."""
EPISODE_KEY = ("replay", "episode")
"""Stored key: unique id of each written episode (segment); the sampler's ``traj_key``."""
VALID = "valid"
"""Stored key: bool ``[1]``, False on padding steps."""
DONE_KEY = ("next", "done")
_STATE_FILE = "sequence_replay_state.pt"


@dataclass
class ReplayConfig:
    """Sequence replay settings.

    Attributes:
        capacity: storage size in decisions (transitions, padding included).
        slice_len: decisions per sampled slice ``T`` (code: 4 macro-steps; add ``burn_in``).
        batch_size: slices per batch ``B``.
        prioritized: prioritized slices (``PrioritizedSliceSampler``; call ``update_priority``).
        alpha, beta: prioritization exponent and importance-sampling correction.
        priority_eta: slice priority ``eta * max|delta| + (1 - eta) * mean|delta|`` (R2D2).
        pad_short: pad episodes shorter than ``slice_len`` (True) or drop them (False).
        max_staged_steps: write a still-running trajectory out once it has this many staged steps.
        device: storage device.
        preallocate: when the storage is created (at the first episode), write zeros over all of it,
            so the run holds its whole replay memory from the start: a machine that cannot hold it
            fails then, not hours in, and the resident memory stays flat instead of growing until the
            buffer is full (``benchmarks/soak.py``). False leaves the pages to be touched as they fill.
    """

    capacity: int = 100_000
    slice_len: int = 4
    batch_size: int = 128
    prioritized: bool = False
    alpha: float = 0.6
    beta: float = 0.4
    priority_eta: float = 0.9
    pad_short: bool = True
    max_staged_steps: int = 10_000
    device: str = "cpu"
    preallocate: bool = True

    def __post_init__(self) -> None:
        if self.slice_len < 1 or self.batch_size < 1:
            raise ValueError("ReplayConfig: slice_len and batch_size must be >= 1")
        if self.capacity < self.slice_len:
            raise ValueError("ReplayConfig: capacity must hold at least one slice")
        if self.max_staged_steps < self.slice_len:
            raise ValueError("ReplayConfig: max_staged_steps must be >= slice_len")


class SequenceReplay:
    """Episode-staging replay buffer that samples ``[B, T]`` slices (see the module docstring).

    Args:
        cfg: :class:`ReplayConfig`.

    Stored / returned keys: everything given to :meth:`extend`, plus ``("replay", "episode")`` and
    ``"valid"``; samples also carry ``"index"`` (storage positions, ``[B, T]``) and, when
    prioritized, ``"priority_weight"`` (importance weights, used by the loss).
    """

    def __init__(self, cfg: ReplayConfig | None = None):
        self.cfg = cfg = cfg or ReplayConfig()
        common = dict(
            slice_len=cfg.slice_len,
            traj_key=EPISODE_KEY,
            strict_length=True,
            truncated_key=None,
            init_key=None,
        )
        if cfg.prioritized:
            sampler = PrioritizedSliceSampler(max_capacity=cfg.capacity, alpha=cfg.alpha, beta=cfg.beta, **common)
        else:
            sampler = SliceSampler(**common)
        storage = LazyTensorStorage(cfg.capacity, device=cfg.device)
        self.buffer = TensorDictReplayBuffer(
            storage=storage,
            sampler=sampler,
            batch_size=cfg.batch_size * cfg.slice_len,
            priority_key="td_error",
        )
        # Checkpoints hold the written rows only, not the whole capacity (see _SaveWrittenRows). Hooks
        # go on after the buffer is built: the buffer gives its storage a fresh checkpointer.
        storage.register_save_hook(_SaveWrittenRows(storage))
        storage.register_load_hook(_PadToCapacity(storage))
        self._staged: dict[int, list[TensorDictBase]] = {}
        self._staged_len: dict[int, int] = {}
        self._next_episode = 0

    # ------------------------------------------------------------------ writing
    def extend(self, td: TensorDictBase) -> None:
        """Add collected transitions (any batch shape, time last; flattened row-major).

        Needs ``("collector", "traj_ids")`` and ``("next", "done")``. Finished episodes are written to
        the storage; unfinished ones wait in the staging area.
        """
        td = td.reshape(-1)
        if td.numel() == 0:
            return
        if TRAJ_KEY not in td.keys(True):
            raise KeyError(f"SequenceReplay.extend needs {TRAJ_KEY} (add it or collect with a TorchRL collector)")
        ids = td.get(TRAJ_KEY).reshape(-1)
        done = td.get(DONE_KEY).reshape(-1).bool()
        for tid in _unique_in_order(ids):
            rows = (ids == tid).nonzero().squeeze(-1)
            part = td[rows]
            cut = done[rows].nonzero().squeeze(-1).tolist()
            start = 0
            for end in cut:  # an episode end inside one trajectory id (robustness: ids not reset)
                self._stage(tid, part[start : end + 1])
                self._write(self._pop(tid))
                start = end + 1
            if start < part.shape[0]:
                self._stage(tid, part[start:])
                if self._staged_len[tid] >= self.cfg.max_staged_steps:
                    self._write(self._pop(tid))

    def flush(self) -> None:
        """Write every staged (unfinished) trajectory to the storage as it is."""
        for tid in list(self._staged):
            self._write(self._pop(tid))

    def _stage(self, tid: int, part: TensorDictBase) -> None:
        self._staged.setdefault(tid, []).append(part)
        self._staged_len[tid] = self._staged_len.get(tid, 0) + part.shape[0]

    def _pop(self, tid: int) -> TensorDictBase:
        parts = self._staged.pop(tid)
        self._staged_len.pop(tid)
        return parts[0] if len(parts) == 1 else torch.cat(parts, 0)

    def _write(self, episode: TensorDictBase) -> None:
        n = episode.shape[0]
        device = episode.get(DONE_KEY).device
        if n < self.cfg.slice_len:
            if not self.cfg.pad_short:
                return
            pad = torch.zeros_like(episode[:1]).expand(self.cfg.slice_len - n).clone()
            episode = episode.clone(False)
            episode.set(VALID, torch.ones(n, 1, dtype=torch.bool, device=device))
            pad.set(VALID, torch.zeros(pad.shape[0], 1, dtype=torch.bool, device=device))
            episode = torch.cat([episode, pad], 0)
        else:
            episode = episode.clone(False)
            episode.set(VALID, torch.ones(n, 1, dtype=torch.bool, device=device))
        m = episode.shape[0]
        episode.set(EPISODE_KEY, torch.full((m,), self._next_episode, dtype=torch.long, device=device))
        self._next_episode += 1
        fresh = not self.buffer._storage.initialized
        self.buffer.extend(episode)
        if fresh and self.cfg.preallocate:
            self._touch_unwritten(m)

    # ------------------------------------------------------------------ reading
    def sample(self) -> TensorDictBase:
        """``[batch_size, slice_len]`` TensorDict of slices, each inside one episode."""
        if len(self.buffer) == 0:
            raise RuntimeError(
                "SequenceReplay.sample: no episode has been written yet (episodes are staged until done)"
            )
        td = self.buffer.sample()
        return td.reshape(self.cfg.batch_size, self.cfg.slice_len)

    def update_priority(self, td: TensorDictBase) -> None:
        """Set slice priorities from a sampled batch after the loss wrote ``"td_error"`` ``[B, T, 1]``.

        Each slice gets ``eta * max + (1 - eta) * mean`` of its ``|delta|`` on every step. No-op for a
        uniform buffer.
        """
        if not self.cfg.prioritized:
            return
        err = td.get("td_error").reshape(td.shape[0], -1).float()
        eta = self.cfg.priority_eta
        prio = eta * err.max(-1).values + (1 - eta) * err.mean(-1)
        prio = prio.unsqueeze(-1).expand(td.shape[0], td.shape[1])
        index = td.get("index")
        index = index.reshape(td.numel(), *index.shape[td.ndim :])  # [B*T] or [B*T, 1] as sampled
        if index.ndim == 2 and index.shape[-1] == 1:
            index = index.squeeze(-1)
        self.buffer.update_priority(index, prio.reshape(-1).clamp(min=1e-6))

    def __len__(self) -> int:
        """Stored decisions (padding included; staged ones excluded)."""
        return len(self.buffer)

    @property
    def num_staged(self) -> int:
        """Decisions waiting in the staging area for their episode to end."""
        return sum(self._staged_len.values())

    @property
    def num_episodes(self) -> int:
        """Episodes (segments) written so far, including overwritten ones."""
        return self._next_episode

    # ------------------------------------------------------------------ checkpoints
    def dumps(self, path: str | os.PathLike) -> None:
        """Save storage, sampler, writer and the staging area under the directory ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        if len(self.buffer) > 0:
            self.buffer.dumps(path / "buffer")
        state = {
            "next_episode": self._next_episode,
            "staged": {tid: [p.cpu() for p in parts] for tid, parts in self._staged.items()},
            "has_buffer": len(self.buffer) > 0,
        }
        torch.save(state, path / _STATE_FILE)

    def loads(self, path: str | os.PathLike, flush_staged: bool = True) -> None:
        """Restore what :meth:`dumps` saved.

        ``flush_staged`` (default): write the restored unfinished trajectories to the storage right
        away, because a resumed collector resets its envs and restarts trajectory ids, so those
        trajectories will never continue (and their ids would collide with new ones).
        """
        path = Path(path)
        state = torch.load(path / _STATE_FILE, weights_only=False)
        if state["has_buffer"]:
            self.buffer.loads(path / "buffer")
            self._restore_last_cursor()
        self._next_episode = int(state["next_episode"])
        self._staged = {int(t): list(parts) for t, parts in state["staged"].items()}
        self._staged_len = {t: sum(p.shape[0] for p in parts) for t, parts in self._staged.items()}
        if flush_staged:
            self.flush()


    def _touch_unwritten(self, written: int) -> None:
        """Write zeros over the storage rows after the first ``written`` (the lazily created storage is
        ``torch.empty``: its pages become resident only when first written)."""
        storage = self.buffer._storage._storage
        for tensor in storage.values(include_nested=True, leaves_only=True):
            tensor[written:].zero_()

    def _restore_last_cursor(self) -> None:
        """Give the loaded storage its "last written index" back.

        TorchRL's storage checkpoint restores the data and the writer's cursor (where the next write
        goes) but not the storage's ``_last_cursor`` (the last written index), which only its
        save hooks use: saving a loaded buffer before any new write then warns "last_cursor is None.
        The replay buffer may not be saved properly". Nothing was lost (this buffer has no save hooks);
        restoring the index from the writer's cursor makes the loaded state equal to the saved one.
        """
        storage, writer = self.buffer._storage, self.buffer._writer
        cursor = getattr(writer, "_cursor", None)
        if len(storage) and cursor is not None:
            storage._set_last_cursor((int(cursor) - 1) % int(storage.max_size))


class _SaveWrittenRows:
    """Storage save hook: write only the rows that hold data.

    TorchRL's tensor-storage checkpoint memory-maps the whole preallocated storage, so every
    checkpoint of a 50,000-decision buffer was ~0.7 GB however little had been collected (a test
    suite wrote 14 GB, and a full disk turns the memmap write into a bus error). Until the buffer
    wraps around, its rows ``[0, len)`` are exactly the written ones; once full, everything is kept.
    """

    def __init__(self, storage: LazyTensorStorage):
        self.storage = storage

    def __call__(self, data: TensorDictBase, path=None) -> TensorDictBase:
        n = len(self.storage)
        return data if n >= self.storage.max_size else data[:n]


class _PadToCapacity:
    """Storage load hook, the inverse of :class:`_SaveWrittenRows`: rows past the saved ones are zeros
    (never sampled: the storage length stays the saved one). Full-size checkpoints pass unchanged."""

    def __init__(self, storage: LazyTensorStorage):
        self.storage = storage

    def __call__(self, data: TensorDictBase, out=None) -> TensorDictBase:
        n, capacity = data.shape[0], int(self.storage.max_size)
        if n == capacity:
            return data
        if n > capacity:
            raise ValueError(
                f"replay checkpoint holds {n} rows but this buffer's capacity is {capacity}: "
                "resume with the saved replay.capacity"
            )
        full = torch.zeros_like(data[:1]).expand(capacity).clone()
        full[:n] = data
        return full


def make_replay_buffer(cfg: ReplayConfig | None = None) -> SequenceReplay:
    """Build a :class:`SequenceReplay` from ``cfg``."""
    return SequenceReplay(cfg)


def _unique_in_order(ids: torch.Tensor) -> list[int]:
    uniq, inverse = torch.unique(ids, return_inverse=True)
    first = torch.full((uniq.numel(),), ids.numel(), dtype=torch.long, device=ids.device)
    first.scatter_reduce_(0, inverse, torch.arange(ids.numel(), device=ids.device), reduce="amin")
    return uniq[first.argsort()].tolist()


__all__ = ["EPISODE_KEY", "TRAJ_KEY", "VALID", "ReplayConfig", "SequenceReplay", "make_replay_buffer"]
