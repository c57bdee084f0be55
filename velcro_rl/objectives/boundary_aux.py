"""Auxiliary loss: predict the peeling boundary from the Q-network's memory (privileged, training only).

The simulator knows where the peel front is (``boundary_point``, ``boundary_normal``,
``boundary_direction``: ``velcro_rl.envs.spec``); a policy never reads these. During training they can
still shape what the recurrent state remembers: a linear head on the decision LSTM's output regresses
them at every step, and its gradient flows into the LSTM, the trunk and the tactile encoder. This is
the standard auxiliary-task device for partially observable RL (e.g. Jaderberg et al. 2017, UNREAL;
Lample & Chaplot 2017 predict game features from a DRQN's state). The tactile-greedy baseline shows
that the boundary is recoverable from touch and pose (``velcro_rl.baselines``); the Q-learning signal
alone (hooks broken per move) rarely teaches the memory to track it within an hour of this machine
(docs/results/learning.md).

What the policy acts on is unchanged: the head is not part of the Q-network, and evaluation needs
neither the head nor privileged observations. The no-force and no-position ablations get the same
loss: what their inputs cannot explain stays a residual.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn

from velcro_rl.envs.spec import (
    BOUNDARY_DIRECTION,
    BOUNDARY_NORMAL,
    BOUNDARY_POINT,
    PRIVILEGED_KEYS,
)

POINT_SCALE = 10.0
"""The boundary point is regressed in decimetres (world frame) so its targets are O(1) like the unit vectors."""


class BoundaryAuxiliary(nn.Module):
    """Linear head ``memory [.., width] -> (normal, direction, point) [.., 9]`` and its masked MSE.

    Args:
        width: size of the feature it reads (the decision LSTM's hidden size; the trunk's output for a
            reactive network).
        weight: factor on the auxiliary loss added to the TD loss (> 0).
    """

    def __init__(self, width: int, weight: float):
        super().__init__()
        if not weight > 0:
            raise ValueError(f"BoundaryAuxiliary: weight must be > 0, got {weight}")
        self.weight = float(weight)
        self.head = nn.Linear(int(width), 9)

    @staticmethod
    def targets(td: TensorDictBase) -> torch.Tensor:
        """``[B, T, 9]`` targets from the root (not ``"next"``) privileged entries of a ``[B, T]`` slice."""
        missing = [k for k in PRIVILEGED_KEYS if k not in td.keys()]
        if missing:
            raise KeyError(
                f"boundary auxiliary loss: the replayed batch has no {missing}; train on an env made with "
                "privileged=True in task_kwargs (the trainer adds it when loss.aux_boundary_weight > 0)"
            )
        return torch.cat(
            [td.get(BOUNDARY_NORMAL), td.get(BOUNDARY_DIRECTION), td.get(BOUNDARY_POINT) * POINT_SCALE], dim=-1
        ).to(torch.float32)

    def forward(self, memory: torch.Tensor, td: TensorDictBase, mask: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """``(loss, errors)`` over the steps where ``mask`` ``[B, T, 1]`` is 1.

        ``memory`` ``[B, T, width]``: the network's feature at the slice's own steps ``s_0..s_{T-1}``.
        ``loss``: the weighted mean squared error. ``errors`` (detached floats): the mean angle errors
        of normal and direction, ``"aux_normal_deg"`` and ``"aux_direction_deg"``, and the point error
        ``"aux_point_cm"``.
        """
        pred, tgt = self.head(memory), self.targets(td)
        err = F.mse_loss(pred, tgt, reduction="none").mean(-1, keepdim=True)
        loss = self.weight * (err * mask).sum() / mask.sum().clamp(min=1.0)
        return loss, self._errors(pred.detach(), tgt, mask.squeeze(-1).bool())

    @staticmethod
    def _errors(pred: torch.Tensor, tgt: torch.Tensor, m: torch.Tensor) -> dict[str, float]:
        def angle(a: torch.Tensor, b: torch.Tensor) -> float:
            cos = F.cosine_similarity(a[m], b[m], dim=-1).clamp(-1.0, 1.0)
            return float(torch.rad2deg(torch.acos(cos)).mean()) if cos.numel() else float("nan")

        point_cm = (pred[..., 6:9] - tgt[..., 6:9])[m].norm(dim=-1) * (100.0 / POINT_SCALE)
        return {
            "aux_normal_deg": angle(pred[..., 0:3], tgt[..., 0:3]),
            "aux_direction_deg": angle(pred[..., 3:6], tgt[..., 3:6]),
            "aux_point_cm": float(point_cm.mean()) if point_cm.numel() else float("nan"),
        }
