"""The quarter-turn-averaged Q-network (``agent.qnet.symmetry=c4``): exact equivariance, its recurrent
state, symmetric normalisation, and training / evaluation on the real simulator."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

import velcro_rl.training.config  # noqa: F401
from velcro_rl.envs import frames
from velcro_rl.modules import QNetConfig, build_q_network
from velcro_rl.modules.symmetry import (
    is_quarter_turn_symmetric,
    quarter_turn_norm_state,
    turn_vectors,
)

CONF = str(Path(__file__).resolve().parents[1] / "conf")
B, T, L, H = 3, 5, 7, 8


def _net(symmetry: str, recurrent: bool = True, **kw):
    torch.manual_seed(0)
    cfg = QNetConfig(tactile_lstm_hidden=16, tactile_hidden=32, feature_dim=8, mlp_hidden=[32, 16],
                     lstm_hidden=H, recurrent=recurrent, symmetry=symmetry, **kw)
    return build_q_network(cfg)


def _slice(turns: int, state_shape=(4, 1, H)) -> TensorDict:
    """A ``[B, T]`` slice of random observations, expressed in the frame turned by ``turns``."""
    g = torch.Generator().manual_seed(1)
    tactile = torch.randn(B, T, L, 12, generator=g)
    position = torch.randn(B, T, 6, generator=g)
    mask = torch.ones(B, T, L, dtype=torch.bool)
    mask[:, :, 5:] = False
    is_init = torch.zeros(B, T, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {"tactile": turn_vectors(tactile, turns), "tactile_mask": mask, "position": turn_vectors(position, turns),
         "is_init": is_init, "recurrent_state_h": torch.zeros(B, T, *state_shape),
         "recurrent_state_c": torch.zeros(B, T, *state_shape)},
        batch_size=[B, T],
    )


def _equivariance_error(net, state_shape=(4, 1, H)) -> float:
    """max |Q(g_j o)[b] - Q(o)[world_action(b, j)]| over turns j, slices and steps."""
    with set_recurrent_mode(True), torch.no_grad():
        base = net(_slice(0, state_shape))["action_value"]
        worst = 0.0
        for j in range(1, 4):
            turned = net(_slice(j, state_shape))["action_value"]
            perm = [frames.world_action(b, j) for b in range(6)]
            worst = max(worst, float((turned - base[..., perm]).abs().max()))
    return worst


@pytest.mark.parametrize("recurrent", [True, False])
def test_the_averaged_network_is_exactly_equivariant(recurrent):
    net = _net("c4", recurrent=recurrent)
    assert _equivariance_error(net) < 1e-5
    # the values are not trivially symmetric: they differ between the horizontal primitives
    with set_recurrent_mode(True), torch.no_grad():
        q = net(_slice(0))["action_value"]
    assert float(q[..., :4].std(-1).min()) > 1e-4


def test_the_plain_network_is_not_equivariant():
    """The check above can fail: without the average, turning the input does not permute the values."""
    assert _equivariance_error(_net("none"), state_shape=(1, H)) > 1e-3


def test_step_by_step_collection_matches_the_recurrent_pass():
    """What the collector computes one decision at a time (and stores) is what the loss recomputes."""
    net = _net("c4")
    td = _slice(0)
    with set_recurrent_mode(True), torch.no_grad():
        whole = net(td.clone())["action_value"]
    state = (torch.zeros(B, 4, 1, H), torch.zeros(B, 4, 1, H))
    steps = []
    with torch.no_grad():
        for t in range(T):
            step = td[:, t].clone()
            step["recurrent_state_h"], step["recurrent_state_c"] = state
            out = net(step)
            steps.append(out["action_value"])
            state = (out["next", "recurrent_state_h"], out["next", "recurrent_state_c"])
    assert torch.allclose(torch.stack(steps, 1), whole, atol=1e-6)
    primer = net.make_primer()
    assert tuple(primer.primers["recurrent_state_h"].shape) == (4, 1, H)


def test_symmetric_statistics_commute_with_the_turn():
    g = torch.Generator().manual_seed(3)
    state = {"tactile": {"loc": torch.randn(12, generator=g), "scale": torch.rand(12, generator=g) + 0.5},
             "position": {"loc": torch.randn(6, generator=g), "scale": torch.rand(6, generator=g) + 0.5}}
    assert not is_quarter_turn_symmetric(state)
    sym = quarter_turn_norm_state(state)
    assert is_quarter_turn_symmetric(sym)
    for key, width in (("tactile", 12), ("position", 6)):
        x = torch.randn(10, width, generator=g)
        loc, scale = sym[key]["loc"], sym[key]["scale"]
        for j in range(4):
            assert torch.allclose((turn_vectors(x, j) - loc) / scale, turn_vectors((x - loc) / scale, j), atol=1e-5)
        # the vertical components keep their statistics
        assert torch.equal(loc.reshape(-1, 3)[:, 2], state[key]["loc"].reshape(-1, 3)[:, 2])
    with pytest.raises(ValueError, match="per channel"):
        quarter_turn_norm_state({"position": {"loc": torch.zeros(1), "scale": torch.ones(1)}})


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="symmetry must be one of"):
        QNetConfig(symmetry="c8")
    from velcro_rl.objectives import DQNConfig, make_loss

    with pytest.raises(ValueError, match="aux_boundary_weight"):
        make_loss(_net("c4"), DQNConfig(aux_boundary_weight=1.0))


@pytest.mark.timeout(600)
def test_trains_and_evaluates_on_the_real_simulator(tmp_path):
    """A real training iteration with the symmetry, its checkpoint's statistics, and an evaluation."""
    from velcro_rl.utils.checkpoint import load_checkpoint
    from velcro_rl.evaluate import evaluate_checkpoint, test_geometries
    from velcro_rl.train import train

    from tiny_training import TINY_REAL

    overrides = [*TINY_REAL, "agent.qnet.symmetry=c4", "train.async_collection=false"]
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose("train", overrides=overrides)
    summary = train(cfg, run_dir=tmp_path)
    assert summary["counters"]["frames"] == 20 and summary["counters"]["updates"] >= 1
    state, _ = load_checkpoint(tmp_path)
    assert is_quarter_turn_symmetric(state["norm_state"])
    results, info = evaluate_checkpoint(tmp_path, test_geometries(2, 1))
    assert len(results) == 1 and results[0].decisions >= 1
