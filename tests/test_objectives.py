"""Tests for velcro_rl.objectives: TD targets (gamma^k, terminal vs truncated), stored recurrent state,
burn-in, double / clipped double Q, target updates, training."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from velcro_rl.modules import QNetConfig, build_q_network
from velcro_rl.objectives import (
    DQNConfig,
    SequenceDQNLoss,
    complete_target_mask,
    make_loss,
    n_step_td_target,
    signed_hyperbolic,
    signed_parabolic,
    td_target,
)

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

L, C = 8, 12


def linear_q(weight: torch.Tensor) -> TensorDictModule:
    """Q(s) = weight @ position: hand-computable values."""
    lin = nn.Linear(6, 6, bias=False)
    with torch.no_grad():
        lin.weight.copy_(weight)
    return TensorDictModule(lin, in_keys=["position"], out_keys=["action_value"])


def onehot(i: int) -> list[float]:
    return [1.0 if j == i else 0.0 for j in range(6)]


def e(i: int, v: float) -> list[float]:
    return [v * x for x in onehot(i)]


def hand_batch() -> TensorDict:
    """Three rows of three macro-steps (see test_td_targets_by_hand for the numbers)."""
    z = [0.0] * 6
    # row 0: terminal at t=2; row 1: truncated at t=2; row 2: two real steps, then padding
    pos = [[e(1, 1), e(0, 2), e(2, 3)], [e(4, 1), e(5, 2), [1.0] * 6], [e(0, 3), e(1, 5), z]]
    nxt = [[e(0, 2), e(2, 3), e(3, 4)], [e(5, 2), [1.0] * 6, e(3, 8)], [e(1, 5), e(5, 6), z]]
    actions = [[1, 0, 2], [4, 5, 0], [0, 1, 0]]
    reward = [[1.0, 2.0, 3.0], [0.5, 0.0, -1.0], [1.0, 1.0, 0.0]]
    k = [[1, 2, 3], [1, 1, 2], [1, 4, 0]]
    term = [[False, False, True], [False, False, False], [False, False, False]]
    trunc = [[False, False, False], [False, False, True], [False, False, False]]
    valid = [[True, True, True], [True, True, True], [True, True, False]]
    B, T = 3, 3
    return TensorDict(
        {
            "position": torch.tensor(pos),
            "action": torch.stack([torch.tensor([onehot(a) for a in row]) for row in actions]).long(),
            "valid": torch.tensor(valid).unsqueeze(-1),
            "next": {
                "position": torch.tensor(nxt),
                "reward": torch.tensor(reward).unsqueeze(-1),
                "macro_steps": torch.tensor(k).unsqueeze(-1),
                "terminated": torch.tensor(term).unsqueeze(-1),
                "truncated": torch.tensor(trunc).unsqueeze(-1),
                "done": (torch.tensor(term) | torch.tensor(trunc)).unsqueeze(-1),
            },
        },
        batch_size=[B, T],
    )


def test_td_targets_by_hand():
    loss = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, double_dqn=True, loss_function="huber")
    td = hand_batch()
    out = loss(td)
    expected = torch.tensor(
        [
            # r + 0.5**k * max Q(s'), terminal cuts the bootstrap
            [1 + 0.5 * 2, 2 + 0.25 * 3, 3.0],
            # truncation keeps it: -1 + 0.5**2 * 8
            [0.5 + 0.5 * 2, 0 + 0.5 * 1, -1 + 0.25 * 8],
            # the last real step bootstraps from its own next obs: 1 + 0.5**4 * 6; padding excluded
            [1 + 0.5 * 5, 1 + 0.0625 * 6, 0.0],
        ]
    ).unsqueeze(-1)
    valid = td["valid"]
    torch.testing.assert_close(td["td_target"] * valid, expected)
    chosen = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 1.0], [3.0, 5.0, 0.0]]).unsqueeze(-1)
    torch.testing.assert_close(td["q_value"] * valid, chosen)
    delta = (chosen - expected).abs() * valid
    torch.testing.assert_close(td["td_error"], delta)
    huber = torch.where(delta < 1, 0.5 * delta**2, delta - 0.5)
    torch.testing.assert_close(out["loss"], huber.sum() / valid.sum())


def test_one_gamma_per_primitive_not_per_decision():
    reward = torch.zeros(3, 1)
    k = torch.tensor([[1], [4], [8]])
    y = td_target(reward, torch.zeros(3, 1, dtype=torch.bool), k, torch.ones(3, 1), 0.96)
    torch.testing.assert_close(y, torch.tensor([[0.96], [0.96**4], [0.96**8]]))


def test_l2_loss_option():
    loss = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, loss_function="l2")
    td = hand_batch()
    out = loss(td)
    delta = td["td_error"]
    torch.testing.assert_close(out["loss"], (delta**2).sum() / td["valid"].sum())


def _set_target_weight(loss, name: str, weight: torch.Tensor) -> None:
    params = getattr(loss, name)
    for key, val in params.items(True, True):
        val.data.copy_(weight)


def test_double_dqn_selects_with_online_evaluates_with_target():
    rev = torch.flip(torch.eye(6), dims=[0]) * 10  # target Q(s)[i] = 10 * s[5 - i]
    for double, t0 in [(True, 1.0 + 0.5 * 0.0), (False, 1.0 + 0.5 * 20.0)]:
        loss = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, double_dqn=double)
        _set_target_weight(loss, "target_value_network_params", rev)
        td = hand_batch()
        loss(td)
        # row 0, t 0: s' = 2 e_0; online argmax 0 -> target Q[0] = 10 * s'[5] = 0; max target = 20
        assert td["td_target"][0, 0, 0].item() == pytest.approx(t0)


def test_clipped_double_q_takes_min_over_two_networks():
    loss = SequenceDQNLoss(
        linear_q(torch.eye(6)), gamma=0.5, clipped_double_q=True, value_network2=linear_q(-torch.eye(6))
    )
    assert len(list(loss.parameters())) == 2
    td = hand_batch()
    out = loss(td)
    # net 1: max s' = 2; net 2: max(-s') = -min(s') = 0 -> min = 0 -> target 1 + 0.5 * 0
    assert td["td_target"][0, 0, 0].item() == pytest.approx(1.0)
    # row 1, t 1: s' = ones -> net 1: 1, net 2: -1 -> min -1 -> 0 + 0.5 * -1
    assert td["td_target"][1, 1, 0].item() == pytest.approx(-0.5)
    assert out["loss"].requires_grad


def test_mid_row_truncation_is_rejected():
    loss = SequenceDQNLoss(linear_q(torch.eye(6)))
    td = hand_batch()
    td["next", "truncated"][1, 0] = True
    td["next", "done"][1, 0] = True
    with pytest.raises(ValueError, match="truncated"):
        loss(td)


# ------------------------------------------------------------------------ recurrent: stored state
def small_q(**kw):
    base = dict(tactile_lstm_hidden=12, tactile_hidden=16, feature_dim=10, mlp_hidden=[24, 16], lstm_hidden=16)
    base.update(kw)
    return build_q_network(QNetConfig(**base))


def collected_episode(q, B=2, T=12, seed=0):
    """A [B, T] batch collected step by step (as a collector would, state carried via "next"), plus the
    full-context Q values of every observation s_0 .. s_T."""
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, L + 1, (B, T + 1), generator=g)
    mask = torch.arange(L) < lengths.unsqueeze(-1)
    obs = {"tactile": torch.randn(B, T + 1, L, C, generator=g) * mask.unsqueeze(-1), "tactile_mask": mask,
           "position": torch.randn(B, T + 1, 6, generator=g)}
    H = q.cfg.lstm_hidden
    h, c = torch.zeros(B, 1, H), torch.zeros(B, 1, H)
    hs, cs, values = [], [], []
    with torch.no_grad():
        for t in range(T + 1):
            td = TensorDict({k: v[:, t] for k, v in obs.items()}, batch_size=[B])
            td.update({"is_init": torch.full((B, 1), t == 0), "recurrent_state_h": h, "recurrent_state_c": c})
            hs.append(h)
            cs.append(c)
            out = q(td)
            values.append(out["action_value"])
            h, c = out["next", "recurrent_state_h"], out["next", "recurrent_state_c"]
    values = torch.stack(values, 1)
    actions = torch.randint(6, (B, T), generator=g)
    root = {k: v[:, :T] for k, v in obs.items()}
    nxt = {k: v[:, 1:] for k, v in obs.items()}
    data = TensorDict(
        {
            **root,
            "is_init": torch.zeros(B, T, 1, dtype=torch.bool).index_fill_(1, torch.tensor([0]), True),
            "recurrent_state_h": torch.stack(hs[:T], 1),
            "recurrent_state_c": torch.stack(cs[:T], 1),
            "action": nn.functional.one_hot(actions, 6),
            "next": {
                **nxt,
                "recurrent_state_h": torch.stack(hs[1:], 1),
                "recurrent_state_c": torch.stack(cs[1:], 1),
                "reward": torch.randn(B, T, 1, generator=g),
                "macro_steps": torch.randint(1, 5, (B, T, 1), generator=g),
                "terminated": torch.zeros(B, T, 1, dtype=torch.bool),
                "truncated": torch.zeros(B, T, 1, dtype=torch.bool),
                "done": torch.zeros(B, T, 1, dtype=torch.bool),
            },
        },
        batch_size=[B, T],
    )
    return data, values, actions


def test_target_pass_starts_from_stored_state_full_context_reference():
    torch.manual_seed(0)
    q = small_q()
    gamma = 0.9
    data, ref, actions = collected_episode(q)
    s = slice(5, 9)  # a slice starting mid-episode
    batch = data[:, s].clone()
    loss, _ = make_loss(q, DQNConfig(gamma=gamma))
    loss(batch)
    k = batch["next", "macro_steps"].float()
    expected = batch["next", "reward"] + gamma**k * ref[:, 6:10].max(-1, keepdim=True).values
    torch.testing.assert_close(batch["td_target"], expected, atol=1e-5, rtol=1e-5)
    q_taken = ref[:, 5:9].gather(-1, actions[:, s].unsqueeze(-1))
    torch.testing.assert_close(batch["q_value"], q_taken, atol=1e-5, rtol=1e-5)
    # the reference really depends on the history: zero states give other next values
    zero = data[:, s].clone()
    for key in ("recurrent_state_h", "recurrent_state_c"):
        zero.set(key, torch.zeros_like(zero[key]))
    loss(zero)
    assert (zero["td_target"] - expected).abs().max() > 1e-3


def test_burn_in_warms_state_and_is_excluded_from_loss():
    torch.manual_seed(0)
    q = small_q()
    data, ref, _ = collected_episode(q, seed=1)
    batch0 = data[:, 2:8].clone()
    loss0, _ = make_loss(q, DQNConfig(burn_in=0))
    loss0(batch0)
    batch2 = data[:, 2:8].clone()
    batch2.set("position", batch2["position"].clone().requires_grad_(True))
    loss2, _ = make_loss(q, DQNConfig(burn_in=2, loss="huber"))
    out2 = loss2(batch2)
    # same values after the burn-in (the state is warmed up, not reset) ...
    torch.testing.assert_close(batch2["q_value"][:, 2:], batch0["q_value"][:, 2:], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(batch2["td_target"], batch0["td_target"], atol=1e-5, rtol=1e-5)
    # ... the first two steps carry no error and the loss is the mean over the others
    assert torch.all(batch2["td_error"][:, :2] == 0) and torch.all(batch2["td_error"][:, 2:] > 0)
    d = batch0["td_error"][:, 2:]
    huber = torch.where(d < 1, 0.5 * d**2, d - 0.5)
    torch.testing.assert_close(out2["loss"], huber.mean(), atol=1e-5, rtol=1e-5)
    # no gradient flows into the burn-in steps
    out2["loss"].backward()
    grad = batch2["position"].grad
    assert torch.all(grad[:, :2] == 0) and grad[:, 2:].abs().sum() > 0


def _fit_fixed_batch(loss, updater, data, steps: int = 40) -> list[float]:
    """The loss of each of ``steps`` Adam updates on the same batch (the target frozen unless its period comes)."""
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    losses = []
    for _ in range(steps):
        out = loss(data.clone())
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        updater.step()
        losses.append(out["loss"].item())
    return losses


def test_training_step_reduces_loss_on_fixed_batch():
    torch.manual_seed(0)
    q = small_q()
    data, _, _ = collected_episode(q, B=4, T=6, seed=2)
    losses = _fit_fixed_batch(*make_loss(q, DQNConfig(hard_period=10_000)), data)
    assert losses[-1] < 0.3 * losses[0]


def _flat(params):
    return torch.cat([v.detach().reshape(-1) for _, v in sorted(params.items(True, True))])


def _train_step(loss, opt, batch):
    out = loss(batch.clone())
    opt.zero_grad()
    out["loss"].backward()
    opt.step()


def test_hard_update_copies_every_period_and_params_are_shared_with_policy():
    torch.manual_seed(0)
    q = small_q(recurrent=False)
    data, _, _ = collected_episode(small_q(), B=2, T=4, seed=3)
    data = data.exclude("recurrent_state_h", "recurrent_state_c", "is_init")
    loss, updater = make_loss(q, DQNConfig(target_update="hard", hard_period=3))
    # online parameters are the policy's own tensors; target parameters are not optimised
    assert {id(p) for p in loss.parameters()} == {id(p) for p in q.parameters()}
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    online, target = loss.value_network_params, loss.target_value_network_params
    torch.testing.assert_close(_flat(online), _flat(target))
    t0 = _flat(target).clone()
    for i in range(1, 4):
        _train_step(loss, opt, data)
        updater.step()
        if i < 3:
            torch.testing.assert_close(_flat(target), t0)
            assert not torch.allclose(_flat(online), t0)
    torch.testing.assert_close(_flat(target), _flat(online))


def test_soft_update_is_polyak_average():
    torch.manual_seed(0)
    q = small_q(recurrent=False)
    data, _, _ = collected_episode(small_q(), B=2, T=4, seed=4)
    data = data.exclude("recurrent_state_h", "recurrent_state_c", "is_init")
    loss, updater = make_loss(q, DQNConfig(target_update="soft", soft_tau=0.25))
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    t0 = _flat(loss.target_value_network_params).clone()
    _train_step(loss, opt, data)
    o1 = _flat(loss.value_network_params).clone()
    updater.step()
    torch.testing.assert_close(_flat(loss.target_value_network_params), 0.75 * t0 + 0.25 * o1)


def test_reactive_and_no_force_networks_train_on_slices():
    torch.manual_seed(0)
    data, _, _ = collected_episode(small_q(), B=2, T=4, seed=5)
    for q in (small_q(recurrent=False), small_q(use_tactile=False)):
        batch = data if q.recurrent_state_keys else data.exclude("recurrent_state_h", "recurrent_state_c")
        loss, _ = make_loss(q, DQNConfig())
        out = loss(batch.clone())
        out["loss"].backward()
        assert torch.isfinite(out["loss"])
        assert all(p.grad is not None for p in q.parameters())


def test_missing_stored_state_is_an_error():
    q = small_q()
    data, _, _ = collected_episode(q, B=1, T=3, seed=6)
    loss, _ = make_loss(q)
    with pytest.raises(KeyError, match="primer"):
        loss(data.exclude("recurrent_state_h"))


def test_burn_in_not_applied_to_slices_starting_an_episode():
    torch.manual_seed(0)
    q = small_q()
    data, ref, _ = collected_episode(q, seed=7)
    batch = data[:, 0:5].clone()  # starts at is_init: exact zero state, nothing to warm up
    batch.set("position", batch["position"].clone().requires_grad_(True))
    loss, _ = make_loss(q, DQNConfig(burn_in=2))
    out = loss(batch)
    assert torch.all(batch["td_error"] > 0)
    torch.testing.assert_close(batch["q_value"], ref[:, :5].gather(-1, batch["action"].argmax(-1, keepdim=True)),
                               atol=1e-5, rtol=1e-5)
    out["loss"].backward()
    assert torch.all(batch["position"].grad.abs().sum(-1) > 0)
    # a short padded episode (2 real steps) still contributes with burn-in 2
    short = data[:, 0:4].clone()
    short.set("valid", torch.tensor([True, True, False, False]).expand(2, 4).unsqueeze(-1).clone())
    out = loss(short)
    assert out["loss"] > 0 and torch.all(short["td_error"][:, :2] > 0)


def test_loss_and_updater_state_dicts_restore_target_and_counter():
    torch.manual_seed(0)
    data, _, _ = collected_episode(small_q(), B=2, T=4, seed=8)
    data = data.exclude("recurrent_state_h", "recurrent_state_c", "is_init")
    loss, updater = make_loss(small_q(recurrent=False), DQNConfig(target_update="hard", hard_period=5))
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    for _ in range(3):
        _train_step(loss, opt, data)
        updater.step()
    loss_state, upd_state = loss.state_dict(), updater.state_dict()
    loss2, updater2 = make_loss(small_q(recurrent=False), DQNConfig(target_update="hard", hard_period=5))
    loss2.load_state_dict(loss_state)
    updater2.load_state_dict(upd_state)
    torch.testing.assert_close(_flat(loss2.value_network_params), _flat(loss.value_network_params))
    torch.testing.assert_close(_flat(loss2.target_value_network_params), _flat(loss.target_value_network_params))
    assert not torch.allclose(_flat(loss2.target_value_network_params), _flat(loss2.value_network_params))
    for _ in range(2):  # steps 4 and 5: the copy happens at 5 in both
        updater.step()
        updater2.step()
    torch.testing.assert_close(_flat(loss2.target_value_network_params), _flat(loss2.value_network_params))


def test_clipped_double_q_default_second_network_is_independent():
    torch.manual_seed(0)
    q = small_q()
    data, _, _ = collected_episode(q, B=2, T=4, seed=9)
    loss, updater = make_loss(q, DQNConfig(clipped_double_q=True, target_update="soft", soft_tau=0.5))
    p1, p2 = _flat(loss.value_network_params), _flat(loss.value_network2_params)
    assert p1.shape == p2.shape and not torch.allclose(p1, p2)
    assert len(list(loss.parameters())) == 2 * len(list(q.parameters()))
    out = loss(data.clone())
    out["loss"].backward()
    assert all(p.grad is not None for p in loss.parameters())
    t2 = _flat(loss.target_value_network2_params).clone()
    updater.step()  # both target networks follow their own online network
    torch.testing.assert_close(_flat(loss.target_value_network2_params), 0.5 * t2 + 0.5 * p2)


def test_flat_batches_are_rejected():
    loss = SequenceDQNLoss(linear_q(torch.eye(6)))
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        loss(hand_batch().reshape(-1))


def test_n_step_targets_by_hand():
    """hand_batch with gamma 0.5 and 2-step targets (V(s) = max s: identity online and target)."""
    loss = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, n_step=2)
    td = hand_batch()
    loss(td)
    expected = torch.tensor(
        [
            # r0 + 0.5 r1 + 0.5 * 0.25 V(s2); r1 + 0.25 r2, and the terminal cuts the bootstrap
            [1 + 0.5 * 2 + 0.125 * 3, 2 + 0.25 * 3, 3.0],
            # the truncated last step still bootstraps: -1 + 0.25 * 8
            [0.5 + 0.5 * 0 + 0.25 * 1, 0 + 0.5 * -1 + 0.125 * 8, -1 + 0.25 * 8],
            # the row's last real step bootstraps from its own next obs; padding adds nothing
            [1 + 0.5 * 1 + 0.5 * 0.0625 * 6, 1 + 0.0625 * 6, 0.0],
        ]
    ).unsqueeze(-1)
    torch.testing.assert_close(td["td_target"] * td["valid"], expected)


def test_one_step_of_n_step_targets_is_the_td_target():
    g = torch.Generator().manual_seed(0)
    reward, value = torch.randn(4, 5, 1, generator=g), torch.randn(4, 5, 1, generator=g)
    k = torch.randint(1, 4, (4, 5, 1), generator=g)
    term = torch.zeros(4, 5, 1, dtype=torch.bool)
    term[1, 2] = True
    valid = torch.ones(4, 5, dtype=torch.bool)
    torch.testing.assert_close(n_step_td_target(reward, term, k, value, valid, 0.9, 1),
                               td_target(reward, term, k, value, 0.9))
    # a long horizon sums every reward up to the end of the row (or its terminal)
    long = n_step_td_target(reward, term, k, value, valid, 0.9, 10)
    d = 0.9 ** k.float()
    by_hand = reward[1, 0] + d[1, 0] * reward[1, 1] + d[1, 0] * d[1, 1] * reward[1, 2]
    torch.testing.assert_close(long[1, 0], by_hand)
    with pytest.raises(ValueError, match="n_step"):
        DQNConfig(n_step=0)


def test_complete_targets_train_only_targets_the_slice_end_did_not_cut():
    """hand_batch, 2-step targets: rows 0 and 1 end their episodes (every target complete); row 2's
    second step has one decision ahead and no episode end, so only the tail completes row 2's first."""
    plain, full = hand_batch(), hand_batch()
    SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, n_step=2)(plain)
    out = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, n_step=2, complete_targets=True)(full)
    trained = full["td_error"][..., 0] > 0
    expected = torch.tensor([[True, True, True], [True, True, True], [True, False, False]])
    assert torch.equal(trained, expected & (plain["td_error"][..., 0] > 0))
    assert plain["td_error"][2, 1, 0] > 0  # the cut target that complete_targets drops
    torch.testing.assert_close(full["td_target"], plain["td_target"])  # the targets are the same ...
    sq = (plain["q_value"] - plain["td_target"]) ** 2
    torch.testing.assert_close(out["loss"], sq[expected].mean())  # ... the loss is over the complete ones


def test_complete_target_mask_counts_decisions_ahead_and_episode_ends():
    valid = torch.tensor([[1, 1, 1, 1, 1, 1], [1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1]]).bool()
    ended = torch.tensor([[0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1]]).bool()
    mask = complete_target_mask(valid, ended, 4)
    assert mask.tolist() == [[True, True, True, False, False, False], [True, True, True, False, False, False],
                             [True] * 6]
    assert complete_target_mask(valid, ended, 1).tolist() == valid.tolist()
    # slices too short to hold one complete target are refused, not trained on episode ends only
    with pytest.raises(ValueError, match="complete_targets with n_step=4 needs slices"):
        SequenceDQNLoss(linear_q(torch.eye(6)), n_step=4, complete_targets=True)(hand_batch())


def test_signed_hyperbolic_is_inverted_by_signed_parabolic():
    x = torch.linspace(-300.0, 300.0, 2001, dtype=torch.float64)
    torch.testing.assert_close(signed_parabolic(signed_hyperbolic(x)), x)
    assert float(signed_hyperbolic(torch.tensor(70.0))) == pytest.approx(7.496, abs=1e-3)  # Q ~ 70 -> ~7.5
    assert torch.all(torch.diff(signed_hyperbolic(x)) > 0)  # increasing: the greedy action is unchanged


def test_value_rescale_fits_h_of_the_return_bootstrapped_from_h_inverse():
    """hand_batch, 1-step: the network's values are read as h(Q); the target is h(r + g^k h^-1(V'))."""
    td = hand_batch()
    out = SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5, value_rescale=True)(td)
    h_inv = signed_parabolic
    v00 = h_inv(torch.tensor(2.0))  # row 0, t = 0: next obs e(0, 2), max = 2
    torch.testing.assert_close(td["td_target"][0, 0, 0], 1 + 0.5 * v00)  # return units
    torch.testing.assert_close(td["q_value"][0, 0, 0], h_inv(torch.tensor(1.0)), rtol=1e-4, atol=1e-4)  # h(Q) = 1
    fitted = signed_hyperbolic(td["td_target"])
    q_h = signed_hyperbolic(td["q_value"])
    m = td["valid"]
    torch.testing.assert_close(out["loss"], ((q_h - fitted) ** 2)[m].mean(), rtol=1e-4, atol=1e-5)
    plain = hand_batch()
    SequenceDQNLoss(linear_q(torch.eye(6)), gamma=0.5)(plain)
    assert (plain["td_target"] - td["td_target"])[m].abs().max() > 0.1  # the option changes the targets


def test_make_loss_passes_the_target_options_and_trains_with_them():
    torch.manual_seed(0)
    q = small_q()
    data, _, _ = collected_episode(q, B=4, T=8, seed=3)
    loss, updater = make_loss(q, DQNConfig(n_step=3, complete_targets=True, value_rescale=True, hard_period=10_000))
    assert loss.complete_targets and loss.value_rescale and loss.n_step == 3
    losses = _fit_fixed_batch(loss, updater, data)
    assert losses[-1] < 0.3 * losses[0]


def _with_boundary(data: TensorDict, seed: int = 0) -> TensorDict:
    """Add privileged boundary entries that depend on the slice's positions (learnable from them)."""
    g = torch.Generator().manual_seed(seed)
    B, T = data.shape
    mix = torch.randn(6, 9, generator=g)
    raw = data["position"] @ mix
    normal = nn.functional.normalize(raw[..., 0:3], dim=-1)
    direction = nn.functional.normalize(raw[..., 3:6], dim=-1)
    data.set("boundary_normal", normal)
    data.set("boundary_direction", direction)
    data.set("boundary_point", 0.05 * torch.tanh(raw[..., 6:9]))
    return data


def test_boundary_auxiliary_adds_a_loss_that_training_lowers():
    torch.manual_seed(0)
    q = small_q()
    data, _, _ = collected_episode(q, B=4, T=6, seed=3)
    data = _with_boundary(data)
    plain, _ = make_loss(q, DQNConfig(hard_period=10_000))
    loss, updater = make_loss(q, DQNConfig(hard_period=10_000, aux_boundary_weight=2.0))
    out_plain, out = plain(data.clone()), loss(data.clone())
    # the TD part is the same; the auxiliary term is added on top, with its weight
    torch.testing.assert_close(out["loss"] - out["aux_loss"], out_plain["loss"])
    assert out["aux_loss"] > 0
    head = dict(loss.auxiliary.named_parameters())
    assert all(p is not None for p in head.values())
    assert {id(p) for p in loss.auxiliary.parameters()} <= {id(p) for p in loss.parameters()}
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    first, first_deg = out["aux_loss"].item(), out["aux_direction_deg"].item()
    assert 0 < first_deg < 180 and out["aux_point_cm"] > 0
    for _ in range(120):  # the L2 TD term shares the trunk's updates
        out = loss(data.clone())
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        updater.step()
    assert out["aux_loss"].item() < 0.3 * first and out["aux_direction_deg"].item() < 0.5 * first_deg
    # its gradient reaches the Q-network (the memory it shapes), not only the head: the network's
    # gradient differs from the TD loss's alone
    def net_grad(module):
        module.zero_grad()
        module(data.clone())["loss"].backward()
        return torch.cat([p.grad.reshape(-1) for n, p in module.named_parameters()
                          if n.startswith("value_network_params") and p.grad is not None])

    assert not torch.allclose(net_grad(loss), net_grad(plain))


def test_boundary_auxiliary_is_excluded_on_padding_and_burn_in():
    torch.manual_seed(0)
    q = small_q()
    data, _, _ = collected_episode(q, B=2, T=6, seed=4)
    data = _with_boundary(data)
    data["is_init"][:] = False  # rows start mid-episode: the burn-in steps are excluded
    loss, _ = make_loss(q, DQNConfig(burn_in=2, aux_boundary_weight=1.0))
    base = loss(data.clone())["aux_loss"]
    spoiled = data.clone()
    spoiled["boundary_point"][:, :2] = 1e3  # only the burn-in steps change
    torch.testing.assert_close(loss(spoiled)["aux_loss"], base)
    spoiled["boundary_point"][:, 3] = 1e3  # a trained step changes the loss
    assert loss(spoiled)["aux_loss"] > 10 * base


def test_boundary_auxiliary_without_privileged_entries_names_them():
    q = small_q()
    data, _, _ = collected_episode(q, B=2, T=4, seed=5)
    loss, _ = make_loss(q, DQNConfig(aux_boundary_weight=1.0))
    with pytest.raises(KeyError, match="privileged=True"):
        loss(data)
    with pytest.raises(ValueError, match="aux_boundary_weight"):
        DQNConfig(aux_boundary_weight=-1.0)


def _constant_state_fixed_point(loss_function: str, updates: int = 1500) -> float:
    """Q of a one-state task (reward 5 per decision, 13 of 256 decisions end the episode), fitted from
    zero by the loss with ``loss_function`` (target copied every 5 updates, plain SGD)."""
    torch.manual_seed(0)
    lin = nn.Linear(6, 6)
    with torch.no_grad():
        lin.weight.zero_()
        lin.bias.zero_()
    net = TensorDictModule(lin, in_keys=["position"], out_keys=["action_value"])
    loss, updater = make_loss(net, DQNConfig(gamma=0.96, loss=loss_function, hard_period=5))
    B = 256
    term = torch.zeros(B, 1, 1, dtype=torch.bool)
    term[:13] = True
    batch = TensorDict({
        "position": torch.zeros(B, 1, 6),
        "action": torch.tensor(onehot(0)).long().expand(B, 1, 6).clone(),
        "valid": torch.ones(B, 1, 1, dtype=torch.bool),
        "next": {"position": torch.zeros(B, 1, 6), "reward": torch.full((B, 1, 1), 5.0),
                 "macro_steps": torch.ones(B, 1, 1, dtype=torch.long), "terminated": term,
                 "truncated": torch.zeros(B, 1, 1, dtype=torch.bool), "done": term.clone()},
    }, batch_size=[B, 1])
    opt = torch.optim.SGD(loss.parameters(), lr=0.5)
    for _ in range(updates):
        opt.zero_grad()
        loss(batch.clone())["loss"].backward()
        opt.step()
        updater.step()
    return float(lin.bias.detach()[0])


def test_l2_learns_the_mean_return_huber_ignores_rare_episode_ends():
    """Why ``loss="l2"`` is the default (docs/touch_experiments.md, "Q-values that ignored the lost
    holds"): at this task's reward scale (hooks per decision, TD errors of tens) Huber's
    unit-slope tails make the fit a median, and a median of targets ignores the decisions (here 5 %)
    that end the episode. L2 converges to the expected return, ``r / (1 - gamma (1 - p))``; Huber to
    about ``r / (1 - gamma)``, the value of an episode that never ends."""
    p_end = 13 / 256
    expected = 5.0 / (1.0 - 0.96 * (1.0 - p_end))  # 56.1
    never_ends = 5.0 / (1.0 - 0.96)  # 125
    assert DQNConfig().loss == "l2"
    assert _constant_state_fixed_point(DQNConfig().loss) == pytest.approx(expected, rel=0.02)
    assert _constant_state_fixed_point("huber") == pytest.approx(never_ends, rel=0.03)
