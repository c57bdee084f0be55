"""Tests for velcro_rl.modules: tactile encoder, (recurrent) Q-network, exploration."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode

from velcro_rl.modules import (
    ExplorationConfig,
    QNetConfig,
    TactileEncoder,
    build_exploration,
    build_q_network,
)

torch.set_num_threads(1)

L, C = 10, 12


def small_cfg(**kw) -> QNetConfig:
    base = dict(tactile_lstm_hidden=16, tactile_hidden=24, feature_dim=12, mlp_hidden=[32, 16], lstm_hidden=16)
    base.update(kw)
    return QNetConfig(**base)


def random_obs(*shape, seed=0) -> dict:
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, L + 1, shape, generator=g)
    mask = torch.arange(L) < lengths.unsqueeze(-1)
    tactile = torch.randn(*shape, L, C, generator=g) * mask.unsqueeze(-1)
    return {"tactile": tactile, "tactile_mask": mask, "position": torch.randn(*shape, 6, generator=g)}


def stepwise(q, obs: dict, is_init: torch.Tensor, h0=None, c0=None):
    """Run ``q`` one decision at a time over ``[B, T]`` data like a collector (state carried via next)."""
    B, T = is_init.shape
    H = q.cfg.lstm_hidden
    h = torch.zeros(B, 1, H) if h0 is None else h0
    c = torch.zeros(B, 1, H) if c0 is None else c0
    values, hs, cs = [], [], []
    for t in range(T):
        init = is_init[:, t]
        # what the primer does on reset: fresh zero state
        h = torch.where(init.view(B, 1, 1), torch.zeros_like(h), h)
        c = torch.where(init.view(B, 1, 1), torch.zeros_like(c), c)
        td = TensorDict({k: v[:, t] for k, v in obs.items()}, batch_size=[B])
        td.update({"is_init": init.unsqueeze(-1), "recurrent_state_h": h, "recurrent_state_c": c})
        hs.append(h)
        cs.append(c)
        out = q(td)
        values.append(out["action_value"])
        h, c = out["next", "recurrent_state_h"], out["next", "recurrent_state_c"]
    return torch.stack(values, 1), torch.stack(hs, 1), torch.stack(cs, 1)


# ----------------------------------------------------------------------------------------- tactile encoder
def test_tactile_encoder_ignores_padding_content_length_and_position():
    torch.manual_seed(0)
    enc = TactileEncoder(C, lstm_hidden=16, hidden=24, feature_dim=150)
    n_valid = 4
    valid = torch.randn(3, n_valid, C)
    # A: valid samples first, zero padding to L
    a = torch.zeros(3, L, C)
    a[:, :n_valid] = valid
    mask_a = torch.arange(L).expand(3, L) < n_valid
    # B: garbage padding, longer L
    b = torch.randn(3, L + 7, C) * 100
    b[:, :n_valid] = valid
    mask_b = torch.arange(L + 7).expand(3, L + 7) < n_valid
    # C: valid samples scattered between garbage (same order)
    c = torch.randn(3, L, C) * 100
    pos = torch.tensor([1, 3, 4, 8])
    c[:, pos] = valid
    mask_c = torch.zeros(3, L, dtype=torch.bool)
    mask_c[:, pos] = True
    out = [enc(TensorDict(tactile=x, tactile_mask=m, batch_size=[3]))["tactile_feature"] for x, m in
           [(a, mask_a), (b, mask_b), (c, mask_c)]]
    assert out[0].shape == (3, 150)
    torch.testing.assert_close(out[0], out[1])
    torch.testing.assert_close(out[0], out[2])
    # but the valid samples do matter (the test would pass trivially for a constant encoder otherwise)
    a2 = a.clone()
    a2[:, n_valid - 1] += 1.0
    out2 = enc(TensorDict(tactile=a2, tactile_mask=mask_a, batch_size=[3]))["tactile_feature"]
    assert (out2 - out[0]).abs().max() > 1e-4


def test_tactile_encoder_any_batch_shape_and_empty_mask():
    torch.manual_seed(0)
    enc = TactileEncoder(C, lstm_hidden=8, hidden=8, feature_dim=5)
    obs = random_obs(2, 3)
    out = enc(TensorDict(tactile=obs["tactile"], tactile_mask=obs["tactile_mask"], batch_size=[2, 3]))
    assert out["tactile_feature"].shape == (2, 3, 5)
    flat = enc(TensorDict(tactile=obs["tactile"][1, 2], tactile_mask=obs["tactile_mask"][1, 2], batch_size=[]))
    torch.testing.assert_close(flat["tactile_feature"], out["tactile_feature"][1, 2])
    # no valid sample: a fixed feature, whatever the padding holds
    empty = torch.zeros(2, L, dtype=torch.bool)
    e1 = enc(TensorDict(tactile=torch.randn(2, L, C), tactile_mask=empty, batch_size=[2]))["tactile_feature"]
    e2 = enc(TensorDict(tactile=torch.zeros(2, L, C), tactile_mask=empty, batch_size=[2]))["tactile_feature"]
    torch.testing.assert_close(e1, e2)


# ----------------------------------------------------------------------------------------- Q-network
@pytest.mark.parametrize("norm", ["layer", "batch", "none"])
@pytest.mark.parametrize("dueling", [False, True])
def test_recurrent_values_equal_stepwise_across_reset(norm, dueling):
    torch.manual_seed(0)
    q = build_q_network(small_cfg(norm=norm, dueling=dueling)).eval()
    B, T = 3, 7
    obs = random_obs(B, T, seed=1)
    is_init = torch.zeros(B, T, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[0, 3] = True  # episode boundary inside row 0
    is_init[2, 5] = True
    with torch.no_grad():
        ref, hs, cs = stepwise(q, obs, is_init)
        td = TensorDict(obs, batch_size=[B, T])
        td.update({"is_init": is_init.unsqueeze(-1), "recurrent_state_h": hs, "recurrent_state_c": cs})
        with set_recurrent_mode(True):
            out = q(td)
    assert out["action_value"].shape == (B, T, 6)
    torch.testing.assert_close(out["action_value"], ref, atol=1e-5, rtol=1e-5)
    # greedy action and value consistent with the values
    assert torch.equal(out["action"].argmax(-1), ref.argmax(-1))
    torch.testing.assert_close(out["chosen_action_value"].squeeze(-1), ref.max(-1).values, atol=1e-5, rtol=1e-5)


def test_recurrent_slice_starting_mid_episode_uses_stored_state():
    torch.manual_seed(0)
    q = build_q_network(small_cfg())
    B, T = 2, 9
    obs = random_obs(B, T, seed=2)
    is_init = torch.zeros(B, T, dtype=torch.bool)
    is_init[:, 0] = True
    with torch.no_grad():
        ref, hs, cs = stepwise(q, obs, is_init)
        s = slice(4, 9)
        td = TensorDict({k: v[:, s] for k, v in obs.items()}, batch_size=[B, 5])
        td.update({"is_init": is_init[:, s].unsqueeze(-1), "recurrent_state_h": hs[:, s],
                   "recurrent_state_c": cs[:, s]})
        with set_recurrent_mode(True):
            out = q(td.clone())
        torch.testing.assert_close(out["action_value"], ref[:, s], atol=1e-5, rtol=1e-5)
        # memory matters: starting the same slice from zeros gives different values
        td.set("recurrent_state_h", torch.zeros_like(hs[:, s]))
        td.set("recurrent_state_c", torch.zeros_like(cs[:, s]))
        with set_recurrent_mode(True):
            zero = q(td)
    assert (zero["action_value"][:, 0] - ref[:, 4]).abs().max() > 1e-4


def test_batchnorm_flattens_time_and_accepts_single_step():
    torch.manual_seed(0)
    q = build_q_network(small_cfg(norm="batch"))
    B, T = 4, 5
    obs = random_obs(B, T, seed=3)
    td = TensorDict(obs, batch_size=[B, T])
    td.update({"is_init": torch.ones(B, T, 1, dtype=torch.bool), "recurrent_state_h": torch.zeros(B, T, 1, 16),
               "recurrent_state_c": torch.zeros(B, T, 1, 16)})
    with set_recurrent_mode(True):
        q(td)  # train mode on [B, T, F]: statistics over B*T samples of F features
    bn = [m for m in q.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bn and all(m.running_mean.shape == (m.num_features,) for m in bn)
    # one unbatched collection step in train mode must not raise
    single = TensorDict({k: v[0, 0] for k, v in obs.items()}, batch_size=[])
    single.update({"is_init": torch.ones(1, dtype=torch.bool), "recurrent_state_h": torch.zeros(1, 16),
                   "recurrent_state_c": torch.zeros(1, 16)})
    assert q(single)["action_value"].shape == (6,)


def test_reactive_network_has_no_primer_and_works_on_b_and_bt():
    torch.manual_seed(0)
    q = build_q_network(small_cfg(recurrent=False))
    assert q.make_primer() is None
    assert q.recurrent_state_keys == []
    assert "is_init" not in q.in_keys
    obs = random_obs(3, 4, seed=4)
    bt = q(TensorDict(obs, batch_size=[3, 4]))
    b = q(TensorDict({k: v[:, 2] for k, v in obs.items()}, batch_size=[3]))
    assert bt["action_value"].shape == (3, 4, 6) and b["action_value"].shape == (3, 6)
    torch.testing.assert_close(bt["action_value"][:, 2], b["action_value"])
    assert bt["action"].shape == (3, 4, 6) and bool((bt["action"].sum(-1) == 1).all())


def test_recurrent_network_primer_matches_state_keys():
    q = build_q_network(small_cfg())
    primer = q.make_primer()
    assert set(primer.primers.keys()) == {"recurrent_state_h", "recurrent_state_c"}
    assert primer.primers["recurrent_state_h"].shape == (1, 16)
    assert q.policy is q


@pytest.mark.parametrize(
    "flags, present, absent",
    [
        (dict(use_tactile=False), {"position"}, {"tactile", "tactile_mask"}),
        (dict(use_position=False), {"tactile", "tactile_mask"}, {"position"}),
        (dict(), {"tactile", "tactile_mask", "position"}, set()),
    ],
)
def test_observation_ablations_build_matching_in_keys(flags, present, absent):
    q = build_q_network(small_cfg(**flags))
    keys = set(q.observation_keys)
    assert present <= keys and not (absent & keys)
    obs = {k: v for k, v in random_obs(2, seed=5).items() if k in keys}
    td = TensorDict(obs, batch_size=[2])
    td.update({"is_init": torch.ones(2, 1, dtype=torch.bool)})
    assert q(td)["action_value"].shape == (2, 6)


def test_config_rejects_no_inputs_and_bad_norm():
    with pytest.raises(ValueError):
        QNetConfig(use_tactile=False, use_position=False)
    with pytest.raises(ValueError):
        QNetConfig(norm="group")


def test_dueling_head_mean_advantage_is_state_value():
    torch.manual_seed(0)
    q = build_q_network(small_cfg(recurrent=False, dueling=True))
    head = q.module[-2].module
    x = torch.randn(5, 16)
    torch.testing.assert_close(head(x).mean(-1, keepdim=True), head.value(x))


def test_collected_values_equal_recurrent_replay_on_fake_env(fake_velcro_factory):
    """Integration: a rollout on the env factory (InitTracker + primer) vs one recurrent pass."""
    from velcro_rl.envs.torchrl_env import EnvConfig, make_env

    torch.manual_seed(0)
    q = build_q_network(small_cfg())
    env = make_env(EnvConfig(tau=2, norm_steps=10), policy_primers=[q.make_primer()],
                   dm_env_factory=fake_velcro_factory(time_limit=6))
    env.set_seed(0)
    with torch.no_grad():
        roll = env.rollout(25, q, break_when_any_done=False)
        assert roll["is_init"][1:].any(), "the rollout should contain a reset inside the row"
        td = roll.unsqueeze(0).exclude("action_value", "chosen_action_value", "action", "q_memory")
        with set_recurrent_mode(True):
            out = q(td)
    torch.testing.assert_close(out["action_value"][0], roll["action_value"], atol=1e-5, rtol=1e-5)


# ----------------------------------------------------------------------------------------- exploration
def test_exponential_schedule_and_checkpoint():
    q = build_q_network(small_cfg(recurrent=False))
    policy, sched = build_exploration(q, ExplorationConfig(schedule="exponential"))
    egreedy = policy.module[-1]
    assert sched.eps == pytest.approx(0.999)
    sched.step(episodes=500)
    assert sched.eps == pytest.approx(0.05 + 0.949 * math.exp(-1.0))
    assert egreedy.eps.item() == pytest.approx(sched.eps)
    state = sched.state_dict()
    _, sched2 = build_exploration(q, ExplorationConfig(schedule="exponential"))
    sched2.load_state_dict(state)
    assert sched2.eps == pytest.approx(sched.eps) and sched2.module.eps.item() == pytest.approx(sched.eps)


def test_linear_schedule_reaches_floor():
    q = build_q_network(small_cfg(recurrent=False))
    cfg = ExplorationConfig(schedule="linear", eps_init=1.0, eps_end=0.1, annealing_frames=100)
    _, sched = build_exploration(q, cfg)
    assert sched.step(frames=50) == pytest.approx(0.55)
    assert sched.step(frames=1000) == pytest.approx(0.1)


def test_exploration_replaces_action_only_when_exploring():
    torch.manual_seed(0)
    q = build_q_network(small_cfg(recurrent=False))
    policy, sched = build_exploration(q, ExplorationConfig(schedule="constant", eps_init=1.0))
    td = TensorDict(random_obs(200, seed=6), batch_size=[200])
    with set_exploration_type(ExplorationType.RANDOM):
        explored = policy(td.clone())
    greedy = q(td.clone())["action"]
    assert (explored["action"].argmax(-1) != greedy.argmax(-1)).float().mean() > 0.5
    assert bool((explored["action"].sum(-1) == 1).all())
    torch.testing.assert_close(explored["action_value"], q(td.clone())["action_value"])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(policy(td.clone())["action"], greedy)


def test_tactile_length_groups_do_not_change_features():
    """Rows of one valid length share an LSTM call (exact groups), or, with more distinct lengths than
    ``exact_groups``, sorted rows share ``buckets`` calls: the features are the same either way and
    equal each row run alone on exactly its valid samples."""
    torch.manual_seed(0)
    from velcro_rl.modules import TactileSequenceNet

    net = TactileSequenceNet(C, lstm_hidden=8, hidden=8, feature_dim=4, buckets=4, exact_groups=L)
    obs = random_obs(40, seed=8)  # lengths 1..L
    obs["tactile_mask"][3] = False  # one empty row
    calls = []
    net.lstm.register_forward_hook(lambda module, args, out: calls.append(args[0].shape))
    exact = net(obs["tactile"], obs["tactile_mask"])
    lengths = obs["tactile_mask"].sum(-1)
    distinct = sorted(set(lengths[lengths > 0].tolist()))
    # one call per distinct valid length, each exactly that long: no padding is run
    assert [shape[1] for shape in calls] == distinct
    assert sum(shape[0] for shape in calls) == int((lengths > 0).sum())
    for groups, buckets in ((0, 4), (0, 1), (len(distinct) - 1, 3)):
        net.exact_groups, net.buckets = groups, buckets
        calls.clear()
        torch.testing.assert_close(exact, net(obs["tactile"], obs["tactile_mask"]))
        assert len(calls) == buckets
    # reference: run each row alone on exactly its valid samples
    for i in (0, 5, 16, 39):
        n = int(obs["tactile_mask"][i].sum())
        out, _ = net.lstm(obs["tactile"][i : i + 1, :n])
        torch.testing.assert_close(exact[i], net.mlp(out[0, -1]))
    torch.testing.assert_close(exact[3], net.mlp(torch.zeros(8)))
