"""Tests of the TorchRL velcro env factory and transforms (velcro_rl.envs.torchrl_env / transforms).

Run against the fake dm_control env in tests/fake_velcro.py (fast unit tests) and against the real
simulator, ``velcro_rl.envs.load`` (imported at module level, so a broken simulator fails, never skips).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs, step_mdp
from torchrl.modules import LSTMModule

import fake_velcro as F
from velcro_rl.envs import spec as S
from velcro_rl.envs.torchrl_env import (
    GEOMETRY_INDEX,
    NORM_SEED_OFFSET,
    EnvConfig,
    make_env,
    make_eval_env,
    normalizer_state,
    policy_observation_keys,
)
from velcro_rl.envs.transforms import DEFAULT_FORCE_THRESHOLD, MacroActionTransform, MaskedObservationNorm

torch.set_num_threads(1)

FORCE_THRESHOLD = 5.0  # fake env: slack primitives peak below 1 N, peeling ones at 10-18 N
FRACTION = 0.95  # fake env: free moves cover ~100 % of delta, moves against the strip 85-95 %


def cfg_for(**kw) -> EnvConfig:
    base = dict(seed=3, tau=4, force_threshold=FORCE_THRESHOLD, displacement_fraction=FRACTION, norm_steps=20)
    base.update(kw)
    return EnvConfig(**base)


def onehot(a: int) -> torch.Tensor:
    out = torch.zeros(S.NUM_ACTIONS, dtype=torch.long)
    out[a] = 1
    return out


# --------------------------------------------------------------------------------- specs and keys


@pytest.mark.parametrize("obs", ["full", "no_force", "no_position"])
@pytest.mark.parametrize("tau", [1, 2, 4, 8])
def test_check_env_specs(obs, tau, fake_velcro_factory):
    env = make_env(cfg_for(obs=obs, tau=tau), dm_env_factory=fake_velcro_factory(time_limit=30))
    check_env_specs(env, seed=None)
    spec = env.observation_spec
    n = F.N_SAMPLES
    if obs != "no_force":
        assert spec[S.TACTILE].shape == (tau * n, S.TACTILE_CHANNELS)
        assert spec[S.TACTILE].dtype == torch.float32
        assert spec["tactile_mask"].shape == (tau * n,) and spec["tactile_mask"].dtype == torch.bool
    assert spec["macro_steps"].shape == (1,) and spec["macro_steps"].dtype == torch.int64
    for key in ("status", "is_init", "step_count", "episode_reward"):
        assert key in spec.keys()
    assert env.action_spec.shape == (S.NUM_ACTIONS,)


def test_ablations_remove_keys(fake_velcro_factory):
    seen = {}
    for obs in ("full", "no_force", "no_position"):
        env = make_env(cfg_for(obs=obs), dm_env_factory=fake_velcro_factory(time_limit=30))
        td = env.rollout(5)
        keys = set(td.keys()) | set(td["next"].keys())
        seen[obs] = keys
        assert "status" in keys  # kept for metrics
        assert set(policy_observation_keys(env_cfg := cfg_for(obs=obs))) <= keys
        assert "status" not in policy_observation_keys(env_cfg)
        spec_keys = set(env.observation_spec.keys())
        if obs == "no_force":
            assert not {S.TACTILE, "tactile_mask"} & (keys | spec_keys)
            assert set(normalizer_state(env)) == {S.POSITION}
        if obs == "no_position":
            assert S.POSITION not in keys | spec_keys
            assert set(normalizer_state(env)) == {S.TACTILE}
    assert {S.TACTILE, "tactile_mask", S.POSITION} <= seen["full"]


# --------------------------------------------------------------------------------- macro-action semantics


def weak_by_hand(rule: str, tactile: np.ndarray, moved: float) -> bool:
    if rule == "force":  # net fingertip force: the grip squeeze cancels
        return np.linalg.norm(tactile[:, 0:3] + tactile[:, 6:9], axis=1).max() < FORCE_THRESHOLD
    return moved >= FRACTION * F.DELTA


def reference_rollout(seed, time_limit, actions, tau, rule):
    """Step the raw dm_control env by hand with the macro-action rule; one record per reset/decision."""
    raw = F.load(seed=seed, time_limit=time_limit)
    ts = raw.reset()
    records = [dict(kind="reset", obs=ts.observation)]
    pos = ts.observation[S.POSITION][:3]
    primitives = 0
    for a in actions:
        tactile, reward, k = [], 0.0, 0
        while True:
            ts = raw.step(a)
            primitives += 1
            k += 1
            tactile.append(ts.observation[S.TACTILE])
            reward += ts.reward
            new = ts.observation[S.POSITION][:3]
            moved = float(np.linalg.norm(new - pos))
            pos = new
            if ts.last() or k == tau or not weak_by_hand(rule, tactile[-1], moved):
                break
        records.append(
            dict(
                kind="step", k=k, reward=reward, tactile=np.concatenate(tactile), obs=ts.observation,
                terminated=ts.last() and ts.discount == 0.0, truncated=ts.last() and ts.discount == 1.0,
                primitives=primitives,
            )
        )
        if ts.last():
            ts = raw.reset()
            pos = ts.observation[S.POSITION][:3]
            primitives = 0
            records.append(dict(kind="reset", obs=ts.observation))
    return records


def torchrl_rollout(env, actions):
    td = env.reset()
    out = [td.clone()]
    for a in actions:
        td.set("action", onehot(a))
        td = env.step(td)
        out.append(td["next"].clone())
        td = step_mdp(td)
        if td["done"].any():
            td = env.reset()
            out.append(td.clone())
    return out


def f32(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64).float()


@pytest.mark.parametrize("rule", ["force", "displacement"])
@pytest.mark.parametrize("tau", [1, 4, 8])
def test_macro_matches_hand_stepping(rule, tau, fake_velcro_factory):
    seed, time_limit = 5, 25
    # mostly horizontal moves (few lost holds), so episodes also reach the time limit
    actions = np.random.default_rng(0).choice(6, size=60, p=[0.22, 0.22, 0.22, 0.22, 0.06, 0.06]).tolist()
    cfg = cfg_for(seed=seed, tau=tau, stop_rule=rule, normalize=False)
    env = make_env(cfg, dm_env_factory=fake_velcro_factory(time_limit=time_limit))
    got = torchrl_rollout(env, actions)
    want = reference_rollout(seed, time_limit, actions, tau, rule)
    assert len(got) == len(want)
    n = F.N_SAMPLES
    counts = dict(repeat=0, cut=0, done_inside=0, terminated=0, truncated=0)
    for g, w in zip(got, want):
        if w["kind"] == "reset":
            assert g["macro_steps"].item() == 0 and g["tactile_mask"].sum().item() == n
            torch.testing.assert_close(g[S.TACTILE][:n], f32(w["obs"][S.TACTILE]), rtol=0, atol=0)
            assert not g["done"].any()
        else:
            k = w["k"]
            assert g["macro_steps"].item() == k
            assert g["reward"].item() == pytest.approx(w["reward"], abs=0)
            mask = g["tactile_mask"]
            assert mask.shape == (tau * n,) and mask[: k * n].all() and not mask[k * n :].any()
            torch.testing.assert_close(g[S.TACTILE][: k * n], f32(w["tactile"]), rtol=0, atol=0)
            assert (g[S.TACTILE][k * n :] == 0).all()
            assert bool(g["terminated"]) == w["terminated"]
            assert bool(g["truncated"]) == w["truncated"]
            assert bool(g["done"]) == (w["terminated"] or w["truncated"])
            counts["repeat"] += k > 1
            counts["cut"] += 1 < k < tau and not (w["terminated"] or w["truncated"])
            counts["done_inside"] += 1 < k < tau and (w["terminated"] or w["truncated"])
            counts["terminated"] += w["terminated"]
            counts["truncated"] += w["truncated"]
        torch.testing.assert_close(g[S.POSITION], f32(w["obs"][S.POSITION]), rtol=0, atol=0)
        torch.testing.assert_close(g[S.STATUS], f32(w["obs"][S.STATUS]), rtol=0, atol=0)
    # the scenario must exercise every branch (otherwise the comparison proves little)
    assert counts["terminated"] >= 2 and counts["truncated"] >= 1
    if tau > 1:
        assert counts["repeat"] >= 3 and counts["cut"] >= 1 and counts["done_inside"] >= 1
    else:
        assert counts["repeat"] == 0


@pytest.mark.parametrize("action,k,terminated", [(0, 5, False), (4, 4, True)])
def test_never_steps_past_done(action, k, terminated, fake_velcro_factory):
    """A macro-step that hits done mid-way stops there; the dm_control env must not have been reset.

    With a huge force threshold every primitive is weak, so only done (or tau) can end the macro-step.
    Seed 3, 5-primitive limit: +x runs into the time limit (truncation), +z peels the strip after 4.
    """
    cfg = cfg_for(tau=8, force_threshold=1e6, normalize=False)
    env = make_env(cfg, dm_env_factory=fake_velcro_factory(time_limit=5))
    dm_env = env.base_env._env
    td = env.reset()
    td.set("action", onehot(action))
    td = env.step(td)["next"]
    assert td["macro_steps"].item() == k and dm_env._step_count == k
    assert td["done"].item() and td["terminated"].item() == terminated and td["truncated"].item() != terminated
    assert dm_env._reset_next_step  # waiting for a reset: no primitive was sent past the end
    assert td["episode_reward"].item() == td["reward"].item()  # rewards of a single episode
    td = env.reset()
    assert td["macro_steps"].item() == 0 and dm_env._step_count == 0 and not td["done"].item()


def test_displacement_rule_direction():
    """Free motion (moved >= fraction * delta) is weak -> repeat; a held-back primitive stops."""
    t = MacroActionTransform(tau=4, stop_rule="displacement", displacement_fraction=0.7, delta=0.1)
    t._last_position = torch.zeros(3, dtype=torch.float64)
    free = TensorDict({S.POSITION: torch.tensor([0.0, 0.0, 0.08, 0, 0, 0], dtype=torch.float64)})
    held = TensorDict({S.POSITION: torch.tensor([0.0, 0.0, 0.05, 0, 0, 0], dtype=torch.float64)})
    assert t.is_weak(free) and not t.is_weak(held)
    net = MacroActionTransform(tau=4, stop_rule="force", force_threshold=5.0)
    finger = MacroActionTransform(tau=4, stop_rule="force", force_threshold=5.0, force_measure="finger")
    tactile = torch.zeros(15, 12, dtype=torch.float64)
    assert net.is_weak(TensorDict({S.TACTILE: tactile})) and finger.is_weak(TensorDict({S.TACTILE: tactile}))
    tactile[7, 6:9] = torch.tensor([3.0, 4.0, 0.1])  # |F2| > 5 N on one sample of finger 2
    assert not net.is_weak(TensorDict({S.TACTILE: tactile})) and not finger.is_weak(TensorDict({S.TACTILE: tactile}))
    tactile[7, 6:9] = 0.0
    tactile[3, 9:12] = 100.0  # torques are not forces
    assert net.is_weak(TensorDict({S.TACTILE: tactile}))
    tactile[:, 1], tactile[:, 7] = 40.0, -40.0  # grip squeeze alone: no net load on the tab
    assert net.is_weak(TensorDict({S.TACTILE: tactile})) and not finger.is_weak(TensorDict({S.TACTILE: tactile}))


def test_finger_measure_never_repeats_with_grip(fake_velcro_factory):
    """The trap behind force_measure="net": single-fingertip magnitudes include the squeeze, so a
    threshold under the grip force never sees weak feedback and tau=8 silently becomes single-step."""
    counts = {}
    for measure in ("net", "finger"):
        cfg = cfg_for(tau=8, normalize=False, force_measure=measure)
        env = make_env(cfg, dm_env_factory=fake_velcro_factory(time_limit=30))
        torch.manual_seed(0)
        td = env.rollout(40, break_when_any_done=False)
        counts[measure] = int((td["next", "macro_steps"] > 1).sum())
    assert counts["finger"] == 0 and counts["net"] > 5


def test_delta_read_from_task(fake_velcro_factory):
    env = make_env(cfg_for(stop_rule="displacement", normalize=False), dm_env_factory=fake_velcro_factory())
    assert env.transform[0].delta == F.DELTA
    env = make_env(cfg_for(stop_rule="displacement", delta=0.01, normalize=False), dm_env_factory=fake_velcro_factory())
    assert env.transform[0].delta == 0.01


# --------------------------------------------------------------------------------- primers


def lstm_primer():
    lstm = LSTMModule(input_size=7, hidden_size=5, in_key="embed", out_key="embed_out")
    return lstm.make_tensordict_primer()


def test_primer_keys_present(fake_velcro_factory):
    primer = lstm_primer()
    env = make_env(cfg_for(), policy_primers=[primer], dm_env_factory=fake_velcro_factory(time_limit=30))
    keys = set(env.observation_spec.keys()) | set(env.state_spec.keys())
    assert {"recurrent_state_h", "recurrent_state_c"} <= keys
    td = env.reset()
    assert td["recurrent_state_h"].shape == (1, 5) and td["is_init"].all()
    check_env_specs(env, seed=None)
    # the same primer object can build a second env (it is cloned)
    make_env(cfg_for(), policy_primers=[primer], dm_env_factory=fake_velcro_factory(time_limit=30))


# --------------------------------------------------------------------------------- normalisation


def test_normalizer_roundtrip_frozen_and_masked(fake_velcro_factory):
    factory = fake_velcro_factory(time_limit=30)
    cfg = cfg_for(tau=4)
    rng_before = torch.get_rng_state()
    env = make_env(cfg, dm_env_factory=factory)
    assert torch.equal(rng_before, torch.get_rng_state())  # estimation left the caller's RNG alone
    state = normalizer_state(env)
    assert set(state) == {S.TACTILE, S.POSITION}
    assert state[S.TACTILE]["loc"].shape == (12,) and state[S.POSITION]["scale"].shape == (6,)
    assert not torch.allclose(state[S.TACTILE]["scale"], torch.ones(12))

    actions = np.random.default_rng(2).integers(0, 6, size=30).tolist()
    first = torchrl_rollout(env, actions)
    assert all(torch.equal(v["loc"], normalizer_state(env)[k]["loc"]) for k, v in state.items())  # frozen
    env.eval()
    torchrl_rollout(env, actions[:5])
    assert all(torch.equal(v["scale"], normalizer_state(env)[k]["scale"]) for k, v in state.items())

    # round trip: a new env from the exported state normalises identically
    env2 = make_env(cfg, norm_state=state, dm_env_factory=factory)
    for k, v in normalizer_state(env2).items():
        assert torch.equal(v["loc"], state[k]["loc"]) and torch.equal(v["scale"], state[k]["scale"])
    second = torchrl_rollout(env2, actions)
    raw = torchrl_rollout(make_env(dataclasses.replace(cfg, normalize=False), dm_env_factory=factory), actions)
    repeated_any = False
    for a, b, r in zip(first, second, raw):
        for key in (S.TACTILE, S.POSITION):
            assert torch.equal(a[key], b[key])
        mask = a["tactile_mask"]
        repeated_any |= bool(mask.sum() > F.N_SAMPLES)
        assert (a[S.TACTILE][~mask] == 0).all()  # padding stays exactly zero
        expected = (r[S.TACTILE] - state[S.TACTILE]["loc"]) / state[S.TACTILE]["scale"]
        torch.testing.assert_close(a[S.TACTILE][mask], expected[mask])
        expected_pos = (r[S.POSITION] - state[S.POSITION]["loc"]) / state[S.POSITION]["scale"]
        torch.testing.assert_close(a[S.POSITION], expected_pos)
    assert repeated_any and (~first[1]["tactile_mask"]).any()

    # the statistics are those of a seeded random rollout: valid tactile rows of decisions, all positions
    ref_env = make_env(dataclasses.replace(cfg, normalize=False, seed=cfg.seed + NORM_SEED_OFFSET), dm_env_factory=factory)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed + NORM_SEED_OFFSET)
        data = ref_env.rollout(cfg.norm_steps, break_when_any_done=False)
    decided = data[data["macro_steps"].squeeze(-1) > 0]
    rows = decided[S.TACTILE][decided["tactile_mask"]].double()
    torch.testing.assert_close(state[S.TACTILE]["loc"], rows.mean(0).float())
    torch.testing.assert_close(state[S.TACTILE]["scale"], rows.std(0).float())
    pos = data[S.POSITION].double()
    torch.testing.assert_close(state[S.POSITION]["loc"], pos.mean(0).float())
    pos_std = pos.std(0)
    torch.testing.assert_close(state[S.POSITION]["scale"], torch.where(pos_std > 1e-6, pos_std, 1.0).float())

    # state_dict carries the statistics too
    norm = [t for t in env.transform if isinstance(t, MaskedObservationNorm)][0]
    assert any(torch.equal(v, state[S.TACTILE]["loc"]) for v in norm.state_dict().values())


def test_normalizer_requires_valid_state(fake_velcro_factory):
    with pytest.raises(ValueError):
        make_env(cfg_for(), norm_state={S.POSITION: {"loc": torch.zeros(6), "scale": torch.ones(6)}},
                 dm_env_factory=fake_velcro_factory())
    assert normalizer_state(make_env(cfg_for(normalize=False), dm_env_factory=fake_velcro_factory())) is None


# --------------------------------------------------------------------------------- batched execution


class FixedActions:
    """A policy that plays a fixed per-env action sequence (batched or not)."""

    def __init__(self, table: torch.Tensor):
        self.table, self.t = table, 0

    def __call__(self, td):
        a = self.table[..., self.t]
        self.t += 1
        td.set("action", torch.nn.functional.one_hot(a, S.NUM_ACTIONS).long())
        return td


def test_parallel_env_matches_single_envs(fake_velcro_factory):
    factory = fake_velcro_factory(time_limit=12)
    cfg = cfg_for(tau=4, num_workers=2)
    steps = 16
    table = torch.randint(0, S.NUM_ACTIONS, (2, steps), generator=torch.Generator().manual_seed(0))
    primer = lstm_primer()
    penv = make_env(cfg, policy_primers=[primer], dm_env_factory=factory)
    try:
        assert isinstance(penv, ParallelEnv) and penv.batch_size == (2,)
        state = normalizer_state(penv)
        assert {"recurrent_state_h", "tactile_mask", "macro_steps"} <= set(penv.observation_spec.keys()) | set(
            penv.state_spec.keys()
        )
        with torch.no_grad():
            batched = penv.rollout(steps, FixedActions(table), break_when_any_done=False)
    finally:
        penv.close()
    single_cfg = dataclasses.replace(cfg, num_workers=1)
    # the batched env estimated its statistics once, exactly as a single env with the same cfg does
    single_state = normalizer_state(make_env(single_cfg, dm_env_factory=factory))
    for k in state:
        assert torch.equal(state[k]["loc"], single_state[k]["loc"])
    for i in range(2):
        env = make_env(dataclasses.replace(single_cfg, seed=cfg.seed + i), norm_state=state, dm_env_factory=factory)
        single = env.rollout(steps, FixedActions(table[i]), break_when_any_done=False)
        for key in (S.TACTILE, "tactile_mask", S.POSITION, S.STATUS, "macro_steps", "step_count"):
            assert torch.equal(batched[i][key], single[key]), key
        for key in ("reward", "done", "terminated", "truncated", "macro_steps", "episode_reward"):
            assert torch.equal(batched[i]["next", key], single["next", key]), key
        assert single["next", "done"].any()  # the comparison crossed an auto-reset


# --------------------------------------------------------------------------------- evaluation set


def yaw_loader(geometry, seed):
    return F.load(geometry=geometry, seed=seed, time_limit=6, privileged=True)


def test_eval_env_plays_geometries_in_order(fake_velcro_factory):
    geometries = [0.0, 1.0, 2.0]
    cfg = cfg_for(tau=2, normalize=False)
    env = make_eval_env(cfg, geometries, geometry_loader=yaw_loader)
    check_env_specs(env, seed=None)  # resets once more: restart from a fresh env below
    env = make_eval_env(cfg, geometries, geometry_loader=yaw_loader)
    env.reset()
    env.set_seed(0)  # resets the dm_control env again: must not skip geometry 0
    td = env.rollout(60, break_when_any_done=False)
    starts = torch.cat([torch.tensor([True]), td["next", "done"].squeeze(-1)[:-1]])
    index = td[GEOMETRY_INDEX].squeeze(-1)[starts].tolist()
    assert index[:4] == [0, 1, 2, 0]
    direction = td["boundary_direction"][starts][:3]
    torch.testing.assert_close(direction[:, :2], torch.tensor([[np.cos(g), np.sin(g)] for g in geometries]).float())
    with pytest.raises(ValueError):
        make_eval_env(cfg_for(tau=2), geometries, geometry_loader=yaw_loader)  # normalize needs the state


# --------------------------------------------------------------------------------- real simulator


def test_real_env_specs_and_macro_steps():
    """The real simulator through the full pipeline: specs conform, macro-steps stay within tau."""
    cfg = EnvConfig(name="case1", seed=0, tau=2, normalize=False)
    env = make_env(cfg)
    check_env_specs(env, seed=None)
    assert env.observation_spec[S.TACTILE].shape[-1] == S.TACTILE_CHANNELS
    torch.manual_seed(0)
    td = env.rollout(3, break_when_any_done=True)
    k = td["next", "macro_steps"].squeeze(-1)
    n = env.observation_spec[S.TACTILE].shape[0] // cfg.tau
    assert ((k >= 1) & (k <= cfg.tau)).all()
    assert torch.equal(td["next", "tactile_mask"].sum(-1), k * n)


def _flat_strip_env(seed=None, **task_kwargs):
    """The real simulator on one untilted, unrotated flat strip (its +x runs toward the attached part)."""
    from velcro_rl.envs import Geometry, load

    return load(Geometry("flat"), seed=seed, **task_kwargs)


@pytest.mark.parametrize("action,slack", [(0, True), (1, False)], ids=["toward_attached_slack", "away_resisted"])
def test_real_macro_steps_repeat_in_the_void_and_stop_on_resistance(action, slack):
    """Default force threshold, real simulator, a third of the strip pre-peeled (the flap lying on the
    surface): moves toward the attached part only take up slack, so the multi-step agent repeats the
    primitive up to tau; moves away from it pull the flap taut at once and stop after one primitive."""
    cfg = EnvConfig(name="flat", seed=0, tau=8, normalize=False)
    env = make_env(cfg, dm_env_factory=_flat_strip_env)
    td = env.reset()
    physics = env.base_env._env.physics
    rows = physics.params.rows
    physics.strip.attached[: 12 * rows] = False  # 12 of 36 columns peeled, lying where they were
    td.set("action", onehot(action))
    nxt = env.step(td)["next"]
    k = int(nxt["macro_steps"])
    forces = nxt[S.TACTILE][: k * 15]
    peak = float((forces[:, 0:3] + forces[:, 6:9]).norm(dim=-1).max())
    if slack:
        assert k == cfg.tau, (k, peak)
        assert peak < DEFAULT_FORCE_THRESHOLD
    else:
        assert k == 1, (k, peak)
        assert peak >= DEFAULT_FORCE_THRESHOLD
    env.close()


# --------------------------------------------------------------------------------- tactile basis


def test_net_grip_basis_is_the_sum_and_half_difference_of_the_fingers():
    """``TactileNetGrip``: channels 0:6 the net wrench, 6:12 the grip; invertible; padding stays zero."""
    from velcro_rl.envs.transforms import TactileNetGrip

    torch.manual_seed(0)
    fingers = torch.randn(5, S.TACTILE_CHANNELS)
    fingers[3:] = 0.0  # padding rows
    out = TactileNetGrip.to_net_grip(fingers)
    assert torch.allclose(out[:, 0:3], fingers[:, 0:3] + fingers[:, 6:9])
    assert torch.allclose(out[:, 3:6], fingers[:, 3:6] + fingers[:, 9:12])
    assert torch.allclose(out[:, 6:9], (fingers[:, 0:3] - fingers[:, 6:9]) / 2)
    back = torch.cat([out[:, 0:6] / 2 + out[:, 6:12], out[:, 0:6] / 2 - out[:, 6:12]], -1)
    assert torch.allclose(back, fingers, atol=1e-6)
    assert torch.equal(out[3:], torch.zeros_like(out[3:]))
    with pytest.raises(ValueError, match="tactile_basis"):
        cfg_for(tactile_basis="wrist")


def test_net_grip_env_matches_the_fingers_env_and_normalises_its_own_channels(fake_velcro_factory):
    """The same episode through both bases: the net_grip tactile is the fingers' one re-expressed, the
    specs conform, and the frozen statistics are those of the new channels (estimated after the basis)."""
    from velcro_rl.envs.transforms import TactileNetGrip

    raw = {}
    for basis in ("fingers", "net_grip"):
        check_env_specs(make_env(cfg_for(tactile_basis=basis), dm_env_factory=fake_velcro_factory()), seed=None)
        env = make_env(cfg_for(tactile_basis=basis, normalize=False), dm_env_factory=fake_velcro_factory())
        td, seen = env.reset(), []
        for a in (4, 0, 2, 4, 1, 3):
            td = env.step(td.set("action", onehot(a)))
            seen.append(td["next", S.TACTILE])
            td = step_mdp(td)
        raw[basis] = torch.stack(seen)
        env.close()
    a, b = raw["fingers"], raw["net_grip"]
    assert torch.allclose(b, TactileNetGrip.to_net_grip(a), atol=1e-5)
    assert not torch.allclose(a, b)
    env = make_env(cfg_for(tactile_basis="net_grip"), dm_env_factory=fake_velcro_factory())
    loc = normalizer_state(env)[S.TACTILE]["loc"]
    env.close()
    reference = make_env(cfg_for(), dm_env_factory=fake_velcro_factory())
    loc_fingers = normalizer_state(reference)[S.TACTILE]["loc"]
    reference.close()
    assert torch.allclose(loc[0:3], loc_fingers[0:3] + loc_fingers[6:9], atol=1e-4)


def test_real_net_grip_channels_hold_the_pull_and_the_squeeze():
    """Real simulator, one +z lift from the grasp on a flat strip: the net channels read the strip's pull
    (the pads' summed force), the grip channels the squeeze (the model's grip force)."""
    cfg = EnvConfig(name="flat", seed=0, tau=1, normalize=False, tactile_basis="net_grip")
    env = make_env(cfg, dm_env_factory=_flat_strip_env)
    td = env.reset()
    td.set("action", onehot(4))  # +z
    nxt = env.step(td)["next"]
    sample = nxt[S.TACTILE][nxt["tactile_mask"]][-1]
    net, grip = sample[0:3].norm(), sample[6:9].norm()
    physics = env.base_env._env.physics
    pads = torch.as_tensor(physics.fingertip_wrenches(), dtype=torch.float32)
    env.close()
    assert torch.allclose(sample[0:3], pads[0, :3] + pads[1, :3], rtol=1e-4, atol=1e-3)  # the last sample is now
    assert net > 10.0, net  # a lift from the grasp pulls the tab at once (~50 N)
    assert abs(float(grip) - physics.params.grip_force) < 0.05 * physics.params.grip_force, grip
