"""What a stand-in for the DXQ-Net network returns to the calibrator (tests that fix the flow by hand)."""

from __future__ import annotations

import torch


def stand_in_output(flows: list[torch.Tensor], sigmas: list[torch.Tensor], image: torch.Tensor, depth: torch.Tensor,
                    return_features: bool):  # fmt: skip
    """``(flows, sigmas)``, or with ``return_features`` also ``(f_depth, f_rgb)`` as DXQNet returns them:
    ``(B, 1, H/8, W/8)`` subsamples of the inputs (the calibrator only passes ``f_rgb`` back in)."""
    if not return_features:
        return flows, sigmas
    return flows, sigmas, (depth[:, :1, ::8, ::8], image[:, :1, ::8, ::8])
