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
    them, and its output at the last valid sample goes through
    ``Linear -> ReLU -> Linear``. Padding (masked-out samples, wherever they are) therefore cannot change
    the result. A sequence with no valid sample (e.g. the reset observation, before any action) gives
    an LSTM summary of zeros.

    Args:
        channels: columns of one tactile sample (12).
        lstm_hidden: LSTM hidden size.
        hidden: width of the first linear layer.
        feature_dim: size of ``z``.
        buckets: rows are grouped by valid length into this many LSTM calls (speed only).
    """

    def __init__(
        self, channels: int = 12, lstm_hidden: int = 234, hidden: int = 512, feature_dim: int = 150, buckets: int = 4
    ):
        super().__init__()
        self.buckets = max(1, int(buckets))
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
        # Rows sorted by length run in a few buckets, each unpacked up to its longest valid prefix; the
        # output at each row's last valid sample is kept. The LSTM is causal, so the padding after it
        # cannot reach it. (On CPU the backward pass of a packed sequence is ~7x slower than this.)
        h = x.new_zeros(n, hidden_size)
        for rows in torch.argsort(lengths).chunk(self.buckets):
            lens = lengths[rows]
            out, _ = self.lstm(x[rows, : max(int(lens.max()), 1)])
            last = out[torch.arange(rows.numel(), device=out.device), (lens - 1).clamp(min=0)]
            h = h.index_copy(0, rows, torch.where((lens > 0).unsqueeze(-1), last, torch.zeros_like(last)))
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
