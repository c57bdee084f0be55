"""Tactile sequence encoder: an LSTM over the samples of one macro-step, then two linear layers."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from velcro_rl.envs.spec import TACTILE

TACTILE_MASK = "tactile_mask"
TACTILE_FEATURE = "tactile_feature"


class TactileSequenceNet(nn.Module):
    """``(tactile [..., L, C], mask [..., L]) -> z [..., feature_dim]``.

    The valid samples (``mask`` True) are moved to the front in their original order, the LSTM runs over
    them as a packed sequence, and its state after the last valid sample goes through
    ``Linear -> ReLU -> Linear``. Padding (masked-out samples, wherever they are) therefore cannot change
    the result. A sequence with no valid sample (e.g. the reset observation, before any action) gives
    an LSTM summary of zeros.

    Args:
        channels: columns of one tactile sample (12).
        lstm_hidden: LSTM hidden size.
        hidden: width of the first linear layer.
        feature_dim: size of ``z``.
    """

    def __init__(self, channels: int = 12, lstm_hidden: int = 234, hidden: int = 512, feature_dim: int = 150):
        super().__init__()
        self.lstm = nn.LSTM(channels, lstm_hidden, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(lstm_hidden, hidden), nn.ReLU(), nn.Linear(hidden, feature_dim))
        self.feature_dim = feature_dim

    def summary(self, tactile: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """LSTM state after the last valid sample, ``[..., lstm_hidden]`` (zeros where none is valid)."""
        lead = tactile.shape[:-2]
        seq_len, channels = tactile.shape[-2:]
        x = tactile.reshape(-1, seq_len, channels)
        m = mask.reshape(-1, seq_len).bool()
        n = x.shape[0]
        hidden_size = self.lstm.hidden_size
        if n == 0:
            return x.new_zeros(*lead, hidden_size)
        # stable sort puts valid samples first, keeping their order
        order = torch.argsort((~m).to(torch.int8), dim=-1, stable=True)
        x = torch.gather(x, 1, order.unsqueeze(-1).expand(-1, -1, channels))
        lengths = m.sum(-1)
        packed = nn.utils.rnn.pack_padded_sequence(
            x, lengths.clamp(min=1).cpu(), batch_first=True, enforce_sorted=False
        )
        _, (h, _) = self.lstm(packed)
        h = h[-1]  # [N, hidden], state after the last valid sample
        h = torch.where((lengths > 0).unsqueeze(-1), h, torch.zeros_like(h))
        return h.reshape(*lead, hidden_size)

    def forward(self, tactile: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.mlp(self.summary(tactile, mask))


class TactileEncoder(TensorDictModule):
    """TensorDict module encoding the tactile history of one macro-step into a feature ``z``.

    In keys: ``"tactile"`` float ``[..., L, 12]`` (zero-padded), ``"tactile_mask"`` bool ``[..., L]``.
    Out key: ``"tactile_feature"`` float ``[..., feature_dim]``.
    Works on any batch shape (``[]``, ``[B]``, ``[B, T]``); it holds no state across decisions.

    Args:
        channels, lstm_hidden, hidden, feature_dim: see :class:`TactileSequenceNet`.
        in_keys, out_key: override the key names.
    """

    def __init__(
        self,
        channels: int = 12,
        lstm_hidden: int = 234,
        hidden: int = 512,
        feature_dim: int = 150,
        *,
        in_keys: tuple = (TACTILE, TACTILE_MASK),
        out_key=TACTILE_FEATURE,
    ):
        super().__init__(
            TactileSequenceNet(channels, lstm_hidden, hidden, feature_dim),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
