"""An image estimator of the peeling boundary (the paper's vision-greedy, section V-D).

:class:`VisionEstimator` reads one RGB-D image of the scene's fixed camera (``VelcroPhysics.rgbd``:
RGB in [0, 1] and depth in metres, 4 x size x size) through torchvision's ResNet-18, its first
convolution widened to 4 channels and trained from scratch (nothing can be downloaded), and three
linear layers, and predicts the boundary point (world frame, centimetres), the outward surface normal
and the tangent toward the attached part (unit vectors). It has no memory: each image is judged on
its own, so where the flap or the gripper hides the boundary from the camera the estimate is a guess
(the paper's self-occlusion).

Inputs are standardised per channel with the training images' mean and standard deviation, stored
with the weights (:meth:`VisionEstimator.save` keeps them in float16 to keep the shipped file small).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from velcro_rl.baselines.estimators.tactile import read_format_file

FORMAT = "velcro_rl.vision_estimator/1"
CHANNELS = 4


def _resnet18():
    try:
        import torchvision
    except ImportError as err:  # an optional dependency
        raise ImportError("vision-greedy needs torchvision: pip install 'velcro-rl[vision]' "
                          "(or `bash scripts/run.sh`, which installs it)") from err
    return torchvision.models.resnet18(weights=None)


class VisionEstimator(nn.Module):
    """ResNet-18 (4 input channels, from scratch) and three linear layers: image -> boundary.

    Args:
      image_size: side of the square images it reads (pixels).
      mean, std: [4] per-channel input standardisation (from the training images; identity by default).
    """

    def __init__(self, image_size: int = 96, mean: torch.Tensor | None = None, std: torch.Tensor | None = None):
        super().__init__()
        self.image_size = int(image_size)
        self.register_buffer("mean", torch.zeros(CHANNELS) if mean is None else torch.as_tensor(mean).float())
        self.register_buffer("std", torch.ones(CHANNELS) if std is None else torch.as_tensor(std).float())
        backbone = _resnet18()
        backbone.conv1 = nn.Conv2d(CHANNELS, 64, kernel_size=7, stride=2, padding=3, bias=False)
        backbone.fc = nn.Identity()
        self.backbone = backbone
        self.head = nn.Sequential(nn.Linear(512, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU(), nn.Linear(128, 9))

    def forward(self, images: torch.Tensor):
        """``images`` [B, 4, S, S] -> ``(point_cm [B, 3], normal [B, 3], direction [B, 3])``."""
        if images.shape[-3:] != (CHANNELS, self.image_size, self.image_size):
            raise ValueError(f"VisionEstimator expects [B, {CHANNELS}, {self.image_size}, {self.image_size}] images, "
                             f"got {tuple(images.shape)}")
        x = (images - self.mean.view(1, -1, 1, 1)) / self.std.view(1, -1, 1, 1)
        out = self.head(self.backbone(x))
        normal = nn.functional.normalize(out[..., 3:6], dim=-1)
        direction = nn.functional.normalize(out[..., 6:9], dim=-1)
        return out[..., 0:3], normal, direction

    def save(self, path: str | Path, metadata: dict | None = None) -> Path:
        """Weights (float16), normaliser, image size and ``metadata`` (how it was made) in one file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {k: (v.half() if v.is_floating_point() and not k.startswith(("mean", "std")) else v)
                 for k, v in self.state_dict().items()}
        torch.save({"format": FORMAT, "image_size": self.image_size, "state_dict": state,
                    "metadata": dict(metadata or {})}, path)
        return path


def load_vision_estimator(path: str | Path) -> tuple[VisionEstimator, dict]:
    """A saved :class:`VisionEstimator` (eval mode, float32) and its metadata; a clear error for
    anything else."""
    blob = read_format_file(path, FORMAT, "vision estimator")
    model = VisionEstimator(image_size=blob["image_size"])
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()})
    model.eval()
    return model, blob.get("metadata", {})
