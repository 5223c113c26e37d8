"""The model's own uncertainty of one frame, at the network size (``--method dxq`` and ``dxq+mi`` only).

Two panels over the network's input image: the per-point uncertainty at the start (points the
gate kept drawn large, the others small; red is uncertain) and the dense uncertainty map. The
pose comes from the large dots only, so this shows what the model based the result on.
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.calibration.visualize import colorize, label, overlay_points, stack_panels


def uncertainty_figure(views: dict[str, np.ndarray]) -> np.ndarray:
    """The per-point and the dense uncertainty, stacked.

    Args:
        views: from :func:`~dxq_lightning.calibration.estimate.frame_views` (``image``,
            ``uv_before``, ``sigma``, ``visible``, ``kept``, ``sigma_map``).

    Returns:
        ``(2 * H, W, 3)`` uint8 RGB at the network size.
    """
    image = views["image"]
    log_sigma = np.log(np.clip(views["sigma"], 1e-6, None))
    vis, kept = views["visible"], views["kept"]
    lo, hi = (
        (float(np.percentile(log_sigma[vis], 2)), float(np.percentile(log_sigma[vis], 98)))
        if vis.any()
        else (0, 1)
    )
    sparse = overlay_points(
        image, views["uv_before"][vis & ~kept], log_sigma[vis & ~kept], radius=0, vmin=lo, vmax=hi
    )
    sparse = overlay_points(
        sparse, views["uv_before"][kept], log_sigma[kept], radius=1, vmin=lo, vmax=hi, dim=1.0
    )
    dense = colorize(np.log(np.clip(views["sigma_map"], 1e-6, None)))
    return stack_panels([
        label(sparse, "uncertainty at the start (red = high, large = kept)"),
        label(dense, "dense uncertainty log(sigma)"),
    ])


__all__ = ["uncertainty_figure"]
