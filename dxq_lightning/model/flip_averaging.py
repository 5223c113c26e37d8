"""Flip averaging: the network run again on the left-right mirrored inputs, the two flows fused.

:func:`mirrored_flow` brings a flow predicted on mirrored inputs back to the unmirrored image and
:func:`fuse_flows` combines two flow estimates by their uncertainty; the
:class:`~dxq_lightning.model.DXQCalibrator` does both with ``flip_averaging`` set.
"""

from __future__ import annotations

import torch

__all__ = ["fuse_flows", "mirrored_flow"]


def mirrored_flow(flow: torch.Tensor) -> torch.Tensor:
    """A flow map predicted on left-right mirrored inputs, expressed in the unmirrored image.

    Mirroring maps column ``x`` to ``W - 1 - x`` and a horizontal displacement ``u`` to ``-u``; the
    vertical component is unchanged. Its own inverse. (An uncertainty map mirrors back with a plain
    ``flip(-1)``: it has no sign.)

    Args:
        flow: ``(B, 2, H, W)`` flow ``(u, v)`` in pixels, on the mirrored image's pixel grid.

    Returns:
        ``(B, 2, H, W)`` the same flow on the original grid.
    """
    flow = flow.flip(-1)
    return torch.cat([-flow[:, :1], flow[:, 1:]], dim=1)


def fuse_flows(
    flow_a: torch.Tensor, sigma_a: torch.Tensor, flow_b: torch.Tensor, sigma_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two flow estimates of the same pixels combined per component by inverse variance.

    ``flow = (w_a flow_a + w_b flow_b) / (w_a + w_b)`` with ``w = 1 / sigma^2``, and
    ``sigma = (w_a + w_b)^(-1/2)``: the estimate the pose layer's ``1 / sigma^2`` weights would make
    of two independent Gaussian measurements. Equal sigmas give the plain mean.

    Args:
        flow_a, sigma_a, flow_b, sigma_b: ``(B, 2, H, W)`` flows (pixels) and their sigma (> 0).

    Returns:
        ``(flow, sigma)`` each ``(B, 2, H, W)``.
    """
    w_a, w_b = sigma_a.pow(-2), sigma_b.pow(-2)
    total = w_a + w_b
    return (w_a * flow_a + w_b * flow_b) / total, total.rsqrt()
