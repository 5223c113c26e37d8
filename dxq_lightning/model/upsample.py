"""Convex upsampling (RAFT): each fine pixel is a learned convex combination of the
3x3 coarse neighbourhood of its coarse pixel, weighted by a softmax mask.

Deviation from RAFT: the coarse field is replicate-padded instead of zero-padded, so a
constant field stays constant up to the image border for any mask (with zero padding,
border pixels are pulled towards zero unless the mask learns to avoid that).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def convex_upsample(field: torch.Tensor, mask: torch.Tensor, factor: int = 8) -> torch.Tensor:
    """Upsample ``field`` by ``factor`` with a 9-neighbour convex combination.

    Args:
        field: (B, D, h, w) coarse field (scale flow values yourself: flow * factor).
        mask: (B, 9 * factor^2, h, w) logits; channel ``k * factor^2 + i * factor + j`` is
            neighbour ``k`` (row-major over the 3x3 neighbourhood) of sub-pixel ``(i, j)``.

    Returns:
        (B, D, h * factor, w * factor).
    """
    batch, dim, height, width = field.shape
    if mask.shape != (batch, 9 * factor**2, height, width):
        raise ValueError(
            f"mask must be (B, {9 * factor**2}, h, w) = {(batch, 9 * factor**2, height, width)} "
            f"for a field of shape {tuple(field.shape)}, got {tuple(mask.shape)}"
        )
    weights = torch.softmax(mask.view(batch, 1, 9, factor, factor, height, width), dim=2)
    padded = F.pad(field, (1, 1, 1, 1), mode="replicate")
    neighbours = F.unfold(padded, kernel_size=3).view(batch, dim, 9, 1, 1, height, width)
    fine = (weights * neighbours).sum(dim=2)  # (B, D, factor, factor, h, w)
    return fine.permute(0, 1, 4, 2, 5, 3).reshape(batch, dim, height * factor, width * factor)
