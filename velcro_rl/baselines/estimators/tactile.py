"""A recurrent estimator of the peeling boundary from touch and proprioception (tactile-greedy).

The paper's tactile-greedy baseline (section V-D) estimates the peeling boundary from the tactile and
position history and hands the estimate to the geometric greedy policy. :class:`BoundaryEstimator`
reads, per primitive move, the move's fingertip signal (``tactile`` [15, 12]: 15 samples of both
fingers' force and torque), the gripper pose (``position`` [6]) and the move just made (one-hot of
the 6 primitives), through an input layer, an LSTM over moves and a small MLP head, and predicts

* the boundary point relative to the grasp point, in centimetres (a displacement of the order of the
  flap's length; predicting it relative to the gripper removes the geometry's offset);
* the outward surface normal and the tangent toward the attached part at the boundary (unit vectors:
  the head's 3-vectors are normalised).

Inputs are standardised with the training set's mean and standard deviation, stored with the
weights (:meth:`BoundaryEstimator.save` / :func:`load_estimator`), so a saved file is all a policy
needs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from velcro_rl.envs import spec

NUM_ACTIONS = spec.NUM_ACTIONS
TACTILE_FEATURES = 15 * 12
FEATURES = TACTILE_FEATURES + 6 + NUM_ACTIONS
"""Per-move input: the flattened tactile block, the gripper pose and the one-hot previous move."""
FORMAT = "velcro_rl.boundary_estimator/1"


def step_features(tactile: np.ndarray, position: np.ndarray, previous_action: int | None) -> np.ndarray:
    """[FEATURES] float32 input of one move (``previous_action`` None at the episode's start)."""
    onehot = np.zeros(NUM_ACTIONS, np.float32)
    if previous_action is not None:
        onehot[int(previous_action)] = 1.0
    return np.concatenate([np.asarray(tactile, np.float32).reshape(-1), np.asarray(position, np.float32).reshape(-1),
                           onehot])


class BoundaryEstimator(nn.Module):
    """LSTM estimator of the peeling boundary (see the module docstring).

    Args:
      hidden: LSTM and MLP width.
      mean, std: [FEATURES] input standardisation (from the training data; identity by default).
    """

    def __init__(self, hidden: int = 128, mean: torch.Tensor | None = None, std: torch.Tensor | None = None):
        super().__init__()
        self.hidden = int(hidden)
        self.register_buffer("mean", torch.zeros(FEATURES) if mean is None else torch.as_tensor(mean).float())
        self.register_buffer("std", torch.ones(FEATURES) if std is None else torch.as_tensor(std).float())
        self.encoder = nn.Sequential(nn.Linear(FEATURES, hidden), nn.ReLU())
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 9))

    def forward(self, features: torch.Tensor, state=None):
        """``features`` [B, T, FEATURES] -> (offset_cm [B, T, 3], normal [B, T, 3], direction [B, T, 3]),
        and the LSTM state to continue from."""
        x = (features - self.mean) / self.std
        h, state = self.lstm(self.encoder(x), state)
        out = self.head(h)
        offset = out[..., 0:3]
        normal = nn.functional.normalize(out[..., 3:6], dim=-1)
        direction = nn.functional.normalize(out[..., 6:9], dim=-1)
        return (offset, normal, direction), state

    def save(self, path: str | Path, metadata: dict | None = None) -> Path:
        """Weights, normaliser and ``metadata`` (how it was made) in one file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": FORMAT, "hidden": self.hidden, "state_dict": self.state_dict(),
                    "metadata": dict(metadata or {})}, path)
        return path


def read_format_file(path: str | Path, fmt: str, what: str) -> dict:
    """A ``torch.save``'d dict whose ``"format"`` is ``fmt``; clear errors for a missing file, an
    unreadable (truncated, not torch) one, or another kind of file. ``what`` names it in the errors."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file {str(path)!r} does not exist")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # truncated or not a torch file
        raise ValueError(f"{what} file {str(path)!r} cannot be read: {err}") from err
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise ValueError(f"{str(path)!r} is not a {what} (format {fmt!r})")
    return blob


def load_estimator(path: str | Path) -> tuple[BoundaryEstimator, dict]:
    """A saved :class:`BoundaryEstimator` (eval mode) and its metadata; a clear error for anything else."""
    blob = read_format_file(path, FORMAT, "boundary estimator")
    model = BoundaryEstimator(hidden=blob["hidden"])
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, blob.get("metadata", {})


def boundary_loss(prediction, target_offset_cm, target_normal, target_direction, mask) -> torch.Tensor:
    """Mean over valid moves of the offset's smooth-L1 error (cm, summed over x, y, z) plus
    ``10 (1 - cos)`` for each unit vector: 1 cm off costs about as much as 25 degrees off, and a far
    boundary (a long flap, tens of cm) does not drown the angles as a squared error would."""
    offset, normal, direction = prediction
    m = mask.float()
    n = m.sum().clamp_min(1.0)
    pos = nn.functional.smooth_l1_loss(offset, target_offset_cm, reduction="none", beta=1.0).sum(-1)
    ang = (1.0 - (normal * target_normal).sum(-1)) + (1.0 - (direction * target_direction).sum(-1))
    return ((pos + 10.0 * ang) * m).sum() / n


@torch.no_grad()
def boundary_errors(model: BoundaryEstimator, batch: dict) -> dict:
    """Held-out errors over the valid moves of ``batch`` (see :mod:`velcro_rl.baselines.estimators.tactile_data`):
    boundary position (cm) and normal / direction angles (degrees), median and mean."""
    prediction, _ = model(batch["features"])
    return prediction_errors(prediction, batch["offset_cm"], batch["normal"], batch["direction"], batch["mask"])


def prediction_errors(prediction, target_point_cm, target_normal, target_direction, mask) -> dict:
    """Position error (cm) and normal / direction angle errors (degrees) of a boundary prediction
    ``(point_cm, normal, direction)`` over the entries where ``mask`` holds: median and mean."""
    point, normal, direction = prediction
    mask = mask.bool()
    pos = (point - target_point_cm).norm(dim=-1)[mask]

    def angle(a, b):
        return torch.rad2deg(torch.arccos((a * b).sum(-1).clamp(-1.0, 1.0)))[mask]

    out = {}
    for name, values in (("position_cm", pos), ("normal_deg", angle(normal, target_normal)),
                         ("direction_deg", angle(direction, target_direction))):
        out[f"{name}_median"] = float(values.median())
        out[f"{name}_mean"] = float(values.mean())
    out["moves"] = int(mask.sum())
    return out
