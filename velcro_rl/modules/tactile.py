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
        buckets: rows are grouped by valid length into this many LSTM calls when they have more than
            ``exact_groups`` distinct lengths (speed only).
        exact_groups: up to this many distinct valid lengths, each length gets its own LSTM call
            (speed only; see :meth:`_length_groups`).
    """

    def __init__(
        self, channels: int = 12, lstm_hidden: int = 234, hidden: int = 512, feature_dim: int = 150, buckets: int = 4,
        exact_groups: int = 8,
    ):
        super().__init__()
        self.buckets = max(1, int(buckets))
        self.exact_groups = max(0, int(exact_groups))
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
        if not bool((m[:, 1:] <= m[:, :-1]).all()):
            # Some valid samples come after padding (MacroActionTransform writes them first, other
            # callers may not): a stable sort puts them first, keeping their order.
            order = torch.argsort((~m).to(torch.int8), dim=-1, stable=True)
            x = torch.gather(x, 1, order.unsqueeze(-1).expand(-1, -1, channels))
        lengths = m.sum(-1)
        # Each group of rows runs unpacked up to its longest valid prefix and keeps the output at each
        # row's last valid sample; the LSTM is causal, so the padding after it cannot reach it. (On CPU
        # the backward pass of a packed sequence is ~7x slower than this.)
        h = x.new_zeros(n, hidden_size)
        for rows in self._length_groups(lengths):
            lens = lengths[rows]
            out, _ = self.lstm(x[rows, : int(lens.max())])
            last = out[torch.arange(rows.numel(), device=out.device), lens - 1]
            h = h.index_copy(0, rows, last)
        return h.reshape(*lead, hidden_size)

    def _length_groups(self, lengths: torch.Tensor) -> list[torch.Tensor]:
        """Row indices per LSTM call; rows without a valid sample are left out (their summary is zero).

        Rows of one valid length share a call when there are at most ``exact_groups`` lengths (the
        multi-step agent's ``15 k`` samples, k = 1..tau: no padding is run at all); otherwise the rows,
        sorted by length, are cut into ``buckets`` calls.
        """
        nonempty = torch.nonzero(lengths > 0).squeeze(1)
        if nonempty.numel() == 0:
            return []
        distinct = torch.unique(lengths[nonempty])
        if distinct.numel() <= self.exact_groups:
            return [nonempty[lengths[nonempty] == length] for length in distinct]
        ordered = nonempty[torch.argsort(lengths[nonempty])]
        return list(ordered.chunk(self.buckets))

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
