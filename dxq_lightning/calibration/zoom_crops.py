"""Zoomed crops where the correction moves the projected points the most, before and after.

A correction of a degree moves points a few pixels: too little to see on a whole frame, plain
at 4x. The crops are the square windows (a quarter of the image's shorter side) whose points
move furthest on average between the start and the result, no two overlapping; each is shown
before and after, zoomed :data:`ZOOM` times, the points coloured by depth as in the overlay.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dxq_lightning.calibration.frame_drawing import FrameDrawing
from dxq_lightning.calibration.overlay import depth_bar, depth_colours
from dxq_lightning.calibration.visualize import draw_points, label, stack_panels

ZOOM = 4
CROPS = 3
MIN_POINTS = 20
"""A window needs this many points in view before and after to be a candidate."""
GAP_PX = 6


@dataclass
class Crop:
    """A square window of the image.

    Attributes:
        top, left: its first row and column; size: its side in pixels.
        shift_px: mean displacement of its points between the start and the result.
        points: points in view in it.
    """

    top: int
    left: int
    size: int
    shift_px: float
    points: int


def crop_size(image_size: tuple[int, int]) -> int:
    """An even side of about a quarter of the image's shorter side (at least 16 pixels)."""
    return max(16, min(image_size) // 8 * 2)


def _cell_sums(uv: np.ndarray, values: np.ndarray, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Sums of ``values (N,)`` over the ``step``-pixel cells the pixels ``uv (N, 2)`` fall in: ``shape``."""
    rows = np.floor(uv[:, 1] + 0.5).astype(np.int64) // step
    cols = np.floor(uv[:, 0] + 0.5).astype(np.int64) // step
    keep = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
    out = np.zeros(shape)
    np.add.at(out, (rows[keep], cols[keep]), values[keep])
    return out


def _windows(cells: np.ndarray) -> np.ndarray:
    """Sums over 2 x 2 cells, one per window of the half-size grid: ``(ny - 1, nx - 1)``."""
    return cells[:-1, :-1] + cells[1:, :-1] + cells[:-1, 1:] + cells[1:, 1:]


def largest_shift_crops(
    uv_before: np.ndarray,
    uv_after: np.ndarray,
    valid: np.ndarray,
    image_size: tuple[int, int],
    size: int,
    count: int = CROPS,
    min_points: int = MIN_POINTS,
) -> list[Crop]:
    """The ``count`` windows of ``size`` x ``size`` pixels whose points move furthest on average.

    Windows lie on a grid of half their size, inside the image; a point counts for the window it
    lands in after the correction, and a window needs ``min_points`` both before and after (so
    that both panels show points). Chosen windows are at least two sizes apart (a spread over
    the image rather than three neighbours).

    Args:
        uv_before, uv_after: ``(N, 2)`` the points' pixels under the start and the result.
        valid: ``(N,)`` bool, the points in view under both.
        image_size: ``(H, W)``.

    Returns:
        Largest mean shift first; fewer than ``count`` when fewer windows qualify.
    """
    H, W = image_size
    step = size // 2
    shape = (H // step, W // step)
    if min(shape) < 2:
        return []
    before, after = uv_before[valid], uv_after[valid]
    shift = np.linalg.norm(after - before, axis=1)
    ones = np.ones(len(shift))
    total = _windows(_cell_sums(after, shift, step, shape))
    number = _windows(_cell_sums(after, ones, step, shape))
    number_before = _windows(_cell_sums(before, ones, step, shape))
    qualifies = (number >= min_points) & (number_before >= min_points)
    mean = np.where(qualifies, total / np.maximum(number, 1), -np.inf)
    chosen: list[Crop] = []
    for flat in np.argsort(-mean, axis=None, kind="stable"):
        i, j = np.unravel_index(flat, mean.shape)
        if not np.isfinite(mean[i, j]) or len(chosen) == count:
            break
        top, left = int(i) * step, int(j) * step
        if all(max(abs(top - c.top), abs(left - c.left)) >= 2 * size for c in chosen):
            chosen.append(Crop(top, left, size, float(mean[i, j]), int(number[i, j])))
    return chosen


def zoomed(image: np.ndarray, crop: Crop, uv: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """``crop`` of ``image`` zoomed :data:`ZOOM` times, with the points ``uv (N, 2)`` drawn at their sub-pixel places.

    Returns:
        ``(ZOOM * size, ZOOM * size, 3)`` uint8 RGB.
    """
    window = image[crop.top : crop.top + crop.size, crop.left : crop.left + crop.size]
    big = cv2.resize(window, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_LINEAR)
    # pixel centres at integers: pixel c of the crop spans [c - 0.5, c + 0.5), zoomed to ZOOM pixels
    local = (uv - np.array([crop.left, crop.top]) + 0.5) * ZOOM - 0.5
    return draw_points(big, local, colours, size=ZOOM - 1)


def crops_figure(drawing: FrameDrawing, depth_limits: tuple[float, float]) -> np.ndarray | None:
    """One row per crop, before | after; the depth colour bar under them. None when no window has points.

    Args:
        depth_limits: ``(vmin, vmax)`` metres, the overlay's colour range.
    """
    before, after = drawing.project(drawing.T_before), drawing.project(drawing.T_after)
    valid = before.inside & after.inside
    crops = largest_shift_crops(before.uv, after.uv, valid, drawing.image_size, crop_size(drawing.image_size))
    if not crops:
        return None
    order = np.argsort(-after.depth, kind="stable")  # far first, as in the overlay
    colours = depth_colours(after.depth[order], *depth_limits)
    rows = []
    for k, crop in enumerate(crops, start=1):
        panels = []
        for name, projection in (("before", before), ("after", after)):
            shown = projection.inside[order]
            panel = zoomed(drawing.image, crop, projection.uv[order][shown], colours[shown])
            panels.append(label(panel, f"{k} {name}"))
        gap = np.full((panels[0].shape[0], GAP_PX, 3), 255, dtype=np.uint8)
        rows.append(np.concatenate([panels[0], gap, panels[1]], axis=1))
        caption = (
            f"crop {k}: columns {crop.left}-{crop.left + crop.size}, rows {crop.top}-{crop.top + crop.size}; "
            f"its points move {crop.shift_px:.1f} px on average"
        )
        rows.append(label(np.full((26, rows[-1].shape[1], 3), 255, dtype=np.uint8), caption))
    rows.append(depth_bar(rows[0].shape[1], *depth_limits))
    return stack_panels(rows)


__all__ = ["CROPS", "Crop", "ZOOM", "crop_size", "crops_figure", "largest_shift_crops", "zoomed"]
