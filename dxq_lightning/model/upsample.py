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
    return apply_convex_weights(field, convex_weights(mask, factor))


def convex_weights(mask: torch.Tensor, factor: int = 8) -> torch.Tensor:
    """The softmax of ``mask`` over the 9 neighbours, for several fields upsampled with one mask.

    Args:
        mask: (B, 9 * factor^2, h, w) logits, as in :func:`convex_upsample`.

    Returns:
        (B, 1, 9, factor, factor, h, w) convex weights.
    """
    batch, channels, height, width = mask.shape
    if channels != 9 * factor**2:
        raise ValueError(f"mask must be (B, {9 * factor**2}, h, w), got {tuple(mask.shape)}")
    return torch.softmax(mask.view(batch, 1, 9, factor, factor, height, width), dim=2)


def apply_convex_weights(field: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """field: (B, D, h, w) and weights from :func:`convex_weights` -> (B, D, h * factor, w * factor)."""
    batch, dim, height, width = field.shape
    factor = weights.shape[3]
    if weights.shape != (batch, 1, 9, factor, factor, height, width):
        raise ValueError(
            f"mask must be (B, {9 * factor**2}, h, w) = {(batch, 9 * factor**2, height, width)} "
            f"for a field of shape {tuple(field.shape)}, got weights {tuple(weights.shape)}"
        )
    padded = F.pad(field, (1, 1, 1, 1), mode="replicate")
    neighbours = F.unfold(padded, kernel_size=3).view(batch, dim, 9, height, width)
    # A contraction over the 9 neighbours (batched matrix products), written straight in the
    # (h, factor, w, factor) order of the fine grid: ~3.5x faster forward + backward on a CPU
    # than materialising the (B, D, 9, factor, factor, h, w) product and summing it.
    fine = torch.einsum(
        "bkijhw,bdkhw->bdhiwj", weights.view(batch, 9, factor, factor, height, width), neighbours
    )
    return fine.reshape(batch, dim, height * factor, width * factor)
