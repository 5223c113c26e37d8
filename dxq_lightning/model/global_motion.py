"""A global motion code for the GRU: what the whole image's correlation says, fed back to every pixel.

The ConvGRU sees a few cells around each pixel, but the calibration flow is one rigid motion: a
translation shows as parallax that differs from pixel to pixel only through the inverse depth, and
a pixel with a weak or ambiguous correlation could read its flow from the rest of the image. On
randomized rigs the network's late-round flow errors are as large as the residual flow itself and
shared by the points of a frame (docs/experiments.md), the signature of a motion the local update
cannot infer.

This block pools the motion features over the image, with learned attention and first-order
moments in the normalised pixel coordinates (so that motions whose flow varies across the image,
roll and parallax with the row, are summarised too), and maps the pooled vector to a code
``g0 + x gx + y gy`` added to the GRU's context input at every pixel. Its output layer starts at
zero, so a network grown with it computes exactly what it computed before (weights of a network
without it load unchanged, :func:`~dxq_lightning.training.resume.load_network_weights`).

Off by default: one trial stage of 768 steps with it was a wash on the tuning rigs (docs/experiments.md).
"""

from __future__ import annotations

import torch
from torch import nn


def normalised_grid(batch: int, height: int, width: int, device, dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates scaled to ``[-1, 1]``: ``(x, y)``, each (B, 1, h, w)."""
    ys = torch.linspace(-1.0, 1.0, height, device=device, dtype=dtype)
    xs = torch.linspace(-1.0, 1.0, width, device=device, dtype=dtype)
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return x.expand(batch, 1, height, width), y.expand(batch, 1, height, width)


class GlobalMotionCode(nn.Module):
    """Attention-pooled motion features -> a position-dependent code of ``out_dim`` channels.

    Args:
        motion_dim: channels of the motion features (the motion encoder's output).
        out_dim: channels of the code (the GRU's context width, to which it is added).
    """

    def __init__(self, motion_dim: int, out_dim: int) -> None:
        super().__init__()
        self.out_dim = int(out_dim)
        self.score = nn.Conv2d(motion_dim, 1, 1)
        self.code = nn.Linear(3 * motion_dim, 3 * out_dim)
        # zero start: uniform attention and no code, so the grown network is the old one
        for layer in (self.score, self.code):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, motion: torch.Tensor) -> torch.Tensor:
        """motion: (B, M, h, w) -> code (B, out_dim, h, w)."""
        batch, _, height, width = motion.shape
        attention = torch.softmax(self.score(motion).flatten(2), dim=-1)  # (B, 1, h*w)
        x, y = normalised_grid(batch, height, width, motion.device, motion.dtype)
        weighted = motion.flatten(2) * attention  # (B, M, h*w)
        moments = [weighted.sum(-1), (weighted * x.flatten(2)).sum(-1), (weighted * y.flatten(2)).sum(-1)]  # (B, M)
        g0, gx, gy = self.code(torch.cat(moments, dim=1)).split(self.out_dim, dim=1)  # each (B, C)
        return g0[..., None, None] + x * gx[..., None, None] + y * gy[..., None, None]
