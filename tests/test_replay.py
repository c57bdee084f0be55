"""Tests for velcro_rl.training.replay: slices inside one episode, padding of short episodes, checkpoints,
prioritized slices, and a collector -> replay -> loss run on the fake velcro env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from velcro_rl.training.replay import EPISODE_KEY, ReplayConfig, make_replay_buffer

torch.set_num_threads(1)


class FakeCollector:
    """Interleaves several envs like a TorchRL collector: batches ``[n_envs, frames]`` flattened row-major,
    unique ``("collector", "traj_ids")``, episodes cut across batches. ``obs = [traj_id, t]``."""

    def __init__(self, lengths_per_env: list[list[int]], frames: int = 5, first_id: int = 0):
        self.lengths = lengths_per_env
        self.frames = frames
        self.next_id = first_id
        self.ep_len: dict[int, int] = {}

    def _stream(self, lengths):
        for n in lengths:
            tid = self.next_id
            self.next_id += 1
            self.ep_len[tid] = n
            for t in range(n):
                yield tid, t, n

    def batches(self):
        streams = [self._stream(lens) for lens in self.lengths]
        while True:
            rows = []
            for s in streams:
                for _ in range(self.frames):
                    item = next(s, None)
                    if item is not None:
                        rows.append(item)
            if not rows:
                return
            tid = torch.tensor([r[0] for r in rows])
            t = torch.tensor([r[1] for r in rows])
            last = torch.tensor([r[1] == r[2] - 1 for r in rows]).unsqueeze(-1)
            yield TensorDict(
                {
                    ("collector", "traj_ids"): tid,
                    "obs": torch.stack([tid, t], -1).float(),
                    "is_init": (t == 0).unsqueeze(-1),
                    "recurrent_state_h": t.float().view(-1, 1, 1).expand(-1, 1, 3).clone(),
                    ("next", "obs"): torch.stack([tid, t + 1], -1).float(),
                    ("next", "done"): last,
                    ("next", "terminated"): last,
                    ("next", "truncated"): torch.zeros_like(last),
                },
                batch_size=[len(rows)],
            )


def fill(rb, collector):
    for batch in collector.batches():
        rb.extend(batch)


def check_slices(sample, ep_len, slice_len):
    tid, t = sample["obs"][..., 0].long(), sample["obs"][..., 1].long()
    valid = sample["valid"].squeeze(-1)
    for b in range(sample.shape[0]):
        n_valid = int(valid[b].sum())
        assert valid[b, :n_valid].all(), "padding must be at the end"
        ids = tid[b, :n_valid]
        assert (ids == ids[0]).all(), f"slice crosses episodes: {ids.tolist()}"
        steps = t[b, :n_valid]
        assert torch.equal(steps, steps[0] + torch.arange(n_valid)), f"non consecutive steps {steps.tolist()}"
        n = ep_len[int(ids[0])]
        if n_valid < slice_len:
            assert n_valid == n and steps[0] == 0, "only whole short episodes are padded"
        else:
            assert steps[-1] < n
        assert (sample[EPISODE_KEY][b] == sample[EPISODE_KEY][b, 0]).all()


def test_slices_never_cross_episodes_with_interleaved_envs():
    g = torch.Generator().manual_seed(0)
    lengths = [torch.randint(1, 16, (12,), generator=g).tolist() for _ in range(3)]
    col = FakeCollector(lengths, frames=5)
    rb = make_replay_buffer(ReplayConfig(capacity=2000, slice_len=4, batch_size=32))
    fill(rb, col)
    assert rb.num_staged == 0 and rb.num_episodes == 36
    short = sum(max(0, 4 - n) for lens in lengths for n in lens)
    assert len(rb) == sum(map(sum, lengths)) + short
    seen = set()
    for _ in range(30):
        s = rb.sample()
        assert s.shape == (32, 4)
        check_slices(s, col.ep_len, 4)
        seen |= set(s["obs"][:, 0, 0].long().tolist())
    # episodes were cut across collector batches of 5 frames, yet slices spanning the cut are drawn
    assert len(seen) > 30


def test_short_episodes_are_padded_not_dropped():
    col = FakeCollector([[2, 12], [1, 9]], frames=4)
    rb = make_replay_buffer(ReplayConfig(capacity=500, slice_len=4, batch_size=64))
    fill(rb, col)
    s = rb.sample()
    check_slices(s, col.ep_len, 4)
    n_valid = s["valid"].squeeze(-1).sum(-1)
    assert {1, 2} <= set(n_valid.tolist()), "short episodes must be sampled"
    pad = ~s["valid"].squeeze(-1)
    assert torch.all(s["obs"][pad] == 0)
    # with padding switched off they are dropped (documented alternative)
    col2 = FakeCollector([[2, 12], [1, 9]], frames=4)
    rb2 = make_replay_buffer(ReplayConfig(capacity=500, slice_len=4, batch_size=64, pad_short=False))
    fill(rb2, col2)
    s2 = rb2.sample()
    assert bool(s2["valid"].all())
    assert set(s2["obs"][:, 0, 0].long().tolist()) <= {1, 3}  # the 12- and 9-step episodes


def test_stored_is_init_state_and_truncation_returned_untouched():
    col = FakeCollector([[20, 20]], frames=7)
    rb = make_replay_buffer(ReplayConfig(capacity=500, slice_len=5, batch_size=64))
    fill(rb, col)
    s = rb.sample()
    t = s["obs"][..., 1]
    assert torch.equal(s["is_init"].squeeze(-1), t == 0)
    assert (t[:, 0] > 0).any(), "some slices must start mid-episode"
    torch.testing.assert_close(s["recurrent_state_h"][..., 0, 0], t)
    assert not s["next", "truncated"].any()
    assert torch.equal(s["next", "done"].squeeze(-1), t == 19)


def test_unfinished_trajectories_wait_until_done():
    rb = make_replay_buffer(ReplayConfig(capacity=100, slice_len=2, batch_size=4))
    col = FakeCollector([[6]], frames=4)
    batches = list(col.batches())
    rb.extend(batches[0])
    assert len(rb) == 0 and rb.num_staged == 4
    with pytest.raises(RuntimeError, match="no episode"):
        rb.sample()
    rb.extend(batches[1])
    assert len(rb) == 6 and rb.num_staged == 0
    check_slices(rb.sample(), col.ep_len, 2)


def test_checkpoint_roundtrip_and_restarted_trajectory_ids(tmp_path):
    cfg = ReplayConfig(capacity=400, slice_len=3, batch_size=16)
    rb = make_replay_buffer(cfg)
    col = FakeCollector([[5, 8, 2], [7, 4]], frames=3)
    batches = list(col.batches())
    for b in batches[:-1]:
        rb.extend(b)
    staged = rb.num_staged
    assert staged > 0
    stored = rb.buffer.storage[: len(rb)].clone()
    rb.dumps(tmp_path / "replay")

    rb2 = make_replay_buffer(cfg)
    rb2.loads(tmp_path / "replay")
    assert len(rb2) >= len(rb) + staged  # staged partial trajectories are flushed on load
    assert rb2.num_staged == 0 and rb2.num_episodes > rb.num_episodes
    restored = rb2.buffer.storage[: len(rb)]
    assert torch.equal(restored["obs"], stored["obs"]) and torch.equal(restored[EPISODE_KEY], stored[EPISODE_KEY])
    # a resumed collector restarts trajectory ids at 0: episodes must still not merge
    col2 = FakeCollector([[6, 6], [5]], frames=3, first_id=0)
    fill(rb2, col2)
    for _ in range(10):
        s = rb2.sample()
        eps = s[EPISODE_KEY]
        assert (eps == eps[:, :1]).all()
        # within one stored episode, steps are consecutive
        valid = s["valid"].squeeze(-1)
        t = s["obs"][..., 1]
        for b in range(s.shape[0]):
            steps = t[b, valid[b]]
            assert torch.equal(steps, steps[0] + torch.arange(len(steps)).float())


def test_empty_buffer_checkpoint(tmp_path):
    cfg = ReplayConfig(capacity=50, slice_len=2, batch_size=2)
    rb = make_replay_buffer(cfg)
    rb.dumps(tmp_path / "r")
    rb2 = make_replay_buffer(cfg)
    rb2.loads(tmp_path / "r")
    assert len(rb2) == 0


def test_prioritized_slices_follow_updated_priorities():
    torch.manual_seed(0)
    cfg = ReplayConfig(capacity=500, slice_len=4, batch_size=32, prioritized=True, alpha=1.0, beta=0.4)
    rb = make_replay_buffer(cfg)
    col = FakeCollector([[20] * 5], frames=10)
    fill(rb, col)
    s = rb.sample()
    assert "priority_weight" in s.keys() and s["index"].shape[:2] == (32, 4)
    hot = 2  # traj id whose slices get a large error
    for _ in range(20):
        s = rb.sample()
        check_slices(s, col.ep_len, 4)
        err = torch.where(s["obs"][..., :1] == hot, 100.0, 0.01)
        s.set("td_error", err)
        rb.update_priority(s)
    counts = torch.zeros(5)
    for _ in range(10):
        s = rb.sample()
        counts += torch.bincount(s["obs"][:, 0, 0].long(), minlength=5).float()
    assert counts[hot] > 0.5 * counts.sum()


def test_collector_replay_loss_on_fake_env(fake_velcro_factory):
    """End to end: Collector on the env factory -> SequenceReplay -> [B, T] slices -> loss step.
    The recurrent pass over a sampled slice, started from the stored state, reproduces the values the
    policy computed step by step during collection."""
    from torchrl.collectors import Collector
    from torchrl.modules import set_recurrent_mode

    from velcro_rl.envs.torchrl_env import EnvConfig, make_env
    from velcro_rl.modules import (
        ExplorationConfig,
        QNetConfig,
        build_exploration,
        build_q_network,
    )
    from velcro_rl.objectives import DQNConfig, make_loss

    torch.manual_seed(0)
    q = build_q_network(QNetConfig(tactile_lstm_hidden=12, tactile_hidden=16, feature_dim=10,
                                   mlp_hidden=[24, 16], lstm_hidden=16))
    env = make_env(EnvConfig(tau=2, norm_steps=10, seed=1), policy_primers=[q.make_primer()],
                   dm_env_factory=fake_velcro_factory(time_limit=8))
    policy, sched = build_exploration(q.policy, ExplorationConfig(schedule="constant", eps_init=0.5))
    collector = Collector(env, policy, frames_per_batch=30, total_frames=120)
    rb = make_replay_buffer(ReplayConfig(capacity=1000, slice_len=3, batch_size=8))
    for data in collector:
        rb.extend(data)
    collector.shutdown()
    assert len(rb) > 0
    batch = rb.sample()
    valid = batch["valid"].squeeze(-1)
    with torch.no_grad(), set_recurrent_mode(True):
        replayed = q(batch.exclude("action_value", "action", "chosen_action_value").clone())
    torch.testing.assert_close(replayed["action_value"][valid], batch["action_value"][valid], atol=1e-5, rtol=1e-5)

    loss, updater = make_loss(q, DQNConfig(gamma=0.96))
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    out = loss(batch)
    opt.zero_grad()
    out["loss"].backward()
    opt.step()
    updater.step()
    assert torch.isfinite(out["loss"]) and batch["td_error"].shape == (8, 3, 1)


def test_circular_overwrite_keeps_slices_inside_episodes():
    g = torch.Generator().manual_seed(1)
    lengths = [torch.randint(1, 12, (30,), generator=g).tolist() for _ in range(2)]
    col = FakeCollector(lengths, frames=4)
    rb = make_replay_buffer(ReplayConfig(capacity=53, slice_len=4, batch_size=64))
    fill(rb, col)
    assert len(rb) == 53 and rb.num_episodes == 60
    for _ in range(20):
        s = rb.sample()
        eps = s[EPISODE_KEY]
        assert (eps == eps[:, :1]).all()
        valid = s["valid"].squeeze(-1)
        tid, t = s["obs"][..., 0], s["obs"][..., 1]
        for b in range(s.shape[0]):
            n = int(valid[b].sum())
            assert valid[b, :n].all() and (tid[b, :n] == tid[b, 0]).all()
            assert torch.equal(t[b, :n], t[b, 0] + torch.arange(n).float())


@pytest.mark.parametrize("prioritized", [False, True], ids=["uniform", "prioritized"])
def test_buffer_restored_mid_run_equals_the_original(tmp_path, prioritized):
    """Every stored entry, the staging area, the writer's and storage's cursors and the sampler state
    survive dumps/loads mid-run (after the storage wrapped around), and both buffers go on alike."""
    import warnings

    cfg = ReplayConfig(capacity=40, slice_len=3, batch_size=8, prioritized=prioritized)
    rb = make_replay_buffer(cfg)
    batches = list(FakeCollector([[5, 8, 2, 9, 7, 6, 11], [7, 4, 10, 3, 8, 9]], frames=3).batches())
    cut = len(batches) - 4
    for b in batches[:cut]:
        rb.extend(b)
    assert rb.num_staged > 0 and len(rb) == cfg.capacity and rb.buffer._writer._cursor < cfg.capacity - 3  # wrapped
    if prioritized:
        torch.manual_seed(1)
        s = rb.sample()
        s.set("td_error", torch.rand(s.shape[0], s.shape[1], 1))
        rb.update_priority(s)
    rb.dumps(tmp_path / "replay")

    rb2 = make_replay_buffer(cfg)
    rb2.loads(tmp_path / "replay", flush_staged=False)
    a, b = rb.buffer, rb2.buffer
    assert len(rb2) == len(rb) and rb2.num_staged == rb.num_staged and rb2.num_episodes == rb.num_episodes
    assert (a._storage[: len(rb)] == b._storage[: len(rb)]).all()  # every key of every entry
    assert a._writer._cursor == b._writer._cursor
    assert int(torch.as_tensor(a._storage._last_cursor).reshape(-1)[-1]) == b._storage._last_cursor
    assert rb._staged.keys() == rb2._staged.keys()
    for tid in rb._staged:
        assert all((x == y).all() for x, y in zip(rb._staged[tid], rb2._staged[tid], strict=True))
    if prioritized:
        idx = torch.arange(len(rb))
        assert torch.equal(torch.as_tensor(a._sampler._sum_tree[idx]), torch.as_tensor(b._sampler._sum_tree[idx]))
        assert a._sampler._max_priority == b._sampler._max_priority
    for seed in range(3):  # the sampler draws the same slices (the prioritized one also uses numpy's RNG)
        torch.manual_seed(seed)
        np.random.seed(seed)
        sa = rb.sample()
        torch.manual_seed(seed)
        np.random.seed(seed)
        sb = rb2.sample()
        assert torch.equal(sa["index"], sb["index"]) and (sa.exclude("index") == sb.exclude("index")).all()

    for batch in batches[cut:]:  # writing goes on at the same place
        rb.extend(batch.clone())
        rb2.extend(batch.clone())
    assert (a._storage[: len(rb)] == b._storage[: len(rb)]).all() and a._writer._cursor == b._writer._cursor
    rb3 = make_replay_buffer(cfg)  # (TorchRL 0.14.1 cannot load a prioritized sampler twice into one buffer)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "last_cursor is None" no longer appears
        rb3.loads(tmp_path / "replay", flush_staged=False)
        rb3.dumps(tmp_path / "again")


def _dir_bytes(path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


@pytest.mark.parametrize("prioritized", [False, True])
def test_checkpoint_of_a_partly_filled_buffer_holds_only_written_rows(tmp_path, prioritized):
    """A checkpoint's size follows what was collected, not the capacity, and still restores every entry
    (rows past the written ones come back as zeros and are never sampled), then writing goes on alike."""
    small = ReplayConfig(capacity=60, slice_len=3, batch_size=4, prioritized=prioritized)
    large = ReplayConfig(capacity=6000, slice_len=3, batch_size=4, prioritized=prioritized)
    batches = list(FakeCollector([[5, 8, 2], [7, 4]], frames=3).batches())
    sizes = {}
    for name, cfg in (("small", small), ("large", large)):
        rb = make_replay_buffer(cfg)
        for b in batches:
            rb.extend(b.clone())
        assert 0 < len(rb) < small.capacity
        rb.dumps(tmp_path / name)
        sizes[name] = _dir_bytes(tmp_path / name / "buffer" / "storage")
        rb2 = make_replay_buffer(cfg)
        rb2.loads(tmp_path / name, flush_staged=False)
        a, b = rb.buffer._storage, rb2.buffer._storage
        assert len(b) == len(a) and b._storage.shape == a._storage.shape == (cfg.capacity,)
        assert (a._storage[: len(a)] == b._storage[: len(a)]).all()
        assert rb.buffer._writer._cursor == rb2.buffer._writer._cursor
        more = list(FakeCollector([[4, 6]], frames=3).batches())
        for batch in more:
            rb.extend(batch.clone())
            rb2.extend(batch.clone())
        assert (a._storage[: len(a)] == b._storage[: len(a)]).all()
    assert sizes["large"] < 1.1 * sizes["small"], sizes  # 100x the capacity, about the same file


@pytest.mark.parametrize("preallocate", [True, False])
def test_preallocated_storage_is_resident_from_the_first_episode(preallocate):
    """With ``preallocate`` the whole storage is written at creation (resident memory flat from then
    on); without it the pages fill as the buffer does. Either way the first episode is intact."""
    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20

    rb = make_replay_buffer(ReplayConfig(capacity=20_000, slice_len=2, batch_size=2, preallocate=preallocate))
    n = 10
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[-1] = True
    data = torch.randn(n, 120, 12)  # 20,000 x 5.6 kB = 110 MB of storage
    before = rss_mb()
    rb.extend(TensorDict({"obs": data, ("collector", "traj_ids"): torch.zeros(n), ("next", "done"): done}, [n]))
    grown = rss_mb() - before
    assert (grown > 80) if preallocate else (grown < 40), grown
    assert torch.equal(rb.buffer.storage[:n]["obs"], data)
