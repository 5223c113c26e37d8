"""The before/after overlay: the scan over the camera's own image, small points coloured by depth.

The image is drawn at full resolution and undimmed, every point as a 2 x 2 pixel square coloured
by its depth through :data:`~dxq_lightning.calibration.visualize.DEPTH_COLORMAP` (red near, blue
far) on a logarithmic scale (most points of a street scene are near: equal ratios of depth get equal
colour steps), far points first so that near ones stay on top. One depth range (the result's 2nd
to 98th percentile, in whole metres) serves every panel, and the colour bar under them shows it.
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.calibration.frame_drawing import FrameDrawing, Projection
from dxq_lightning.calibration.visualize import (
    colormap_colours,
    colour_bar,
    depth_range,
    draw_points,
    label,
    stack_panels,
)

POINT_SIZE = 2
"""Side of a point's square in pixels: small enough to see the image edge it should sit on."""


def depth_overlay(
    image: np.ndarray, projection: Projection, vmin: float, vmax: float, size: int = POINT_SIZE
) -> np.ndarray:
    """The projected points in view over ``image (H, W, 3)``, coloured by depth in ``[vmin, vmax]`` metres.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    inside = projection.inside
    depth = projection.depth[inside]
    order = np.argsort(-depth, kind="stable")  # far first: near points are drawn on top
    colours = depth_colours(depth[order], vmin, vmax)
    return draw_points(image, projection.uv[inside][order], colours, size)


def depth_colours(depth: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """``(N,)`` depths (m) to ``(N, 3)`` uint8 RGB: the overlay's colours, logarithmic in ``[vmin, vmax]``."""
    return colormap_colours(depth, vmin, vmax, log=True)


def depth_bar(width: int, vmin: float, vmax: float) -> np.ndarray:
    """The colour bar of :func:`depth_colours`: ``(BAR_HEIGHT, width, 3)`` uint8 RGB."""
    return colour_bar(width, vmin, vmax, "depth along the optical axis (m, log scale): red near, blue far", log=True)


def overlay_figure(drawing: FrameDrawing) -> tuple[np.ndarray, tuple[float, float]]:
    """Panels before, after[, ground truth], stacked, with the depth colour bar under them.

    Returns:
        ``(figure (R * H + BAR_HEIGHT, W, 3) uint8 RGB, (vmin, vmax) the depth range in metres)``.
    """
    projections = [(title, drawing.project(T)) for title, T in drawing.poses()]
    after = projections[1][1]
    vmin, vmax = depth_range(after.depth[after.inside])
    panels = [label(depth_overlay(drawing.image, p, vmin, vmax), title) for title, p in projections]
    panels.append(depth_bar(drawing.image_size[1], vmin, vmax))
    return stack_panels(panels), (vmin, vmax)


__all__ = ["POINT_SIZE", "depth_bar", "depth_colours", "depth_overlay", "overlay_figure"]
