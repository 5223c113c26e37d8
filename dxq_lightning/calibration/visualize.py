"""Pictures for people: LiDAR points over images, colour maps, labelled panels.

Pure NumPy/OpenCV on ``uint8`` arrays, so the same drawings serve TensorBoard panels,
``dxq calibrate`` reports and the notebook.
"""

from __future__ import annotations

import cv2
import numpy as np


def colorize(
    values: np.ndarray,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
) -> np.ndarray:
    """Map scalars to RGB colours.

    Args:
        values: ``(...)`` array of scalars.
        vmin, vmax: range mapped to the ends of the colour map (default: 2nd/98th percentiles).
        colormap: an OpenCV colour map id.

    Returns:
        ``(..., 3)`` uint8 RGB.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    if vmin is None:
        vmin = float(np.percentile(finite, 2)) if finite.size else 0.0
    if vmax is None:
        vmax = float(np.percentile(finite, 98)) if finite.size else 1.0
    scaled = np.clip((values - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    scaled = np.nan_to_num(scaled, nan=0.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], colormap)[:, 0, ::-1]
    return lut[(scaled * 255).astype(np.uint8)]


def overlay_points(
    image: np.ndarray,
    uv: np.ndarray,
    values: np.ndarray,
    radius: int = 1,
    vmin: float | None = None,
    vmax: float | None = None,
    dim: float = 0.6,
) -> np.ndarray:
    """Draw projected points over a dimmed image, coloured by ``values`` (e.g. inverse depth).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        uv: ``(N, 2)`` pixel coordinates (points outside the image are skipped).
        values: ``(N,)`` scalars for the colour.
        radius: dot radius in pixels (0 = single pixel).
        vmin, vmax: colour range, see :func:`colorize`.
        dim: brightness factor of the background image.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    out = (image.astype(np.float32) * dim).astype(np.uint8)
    H, W = out.shape[:2]
    cols = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    rows = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H) & np.isfinite(values)
    if not inside.any():
        return out
    colours = colorize(values[inside], vmin, vmax)
    # Far points first, so near ones are drawn on top.
    order = np.argsort(values[inside])
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            r = np.clip(rows[inside][order] + dr, 0, H - 1)
            c = np.clip(cols[inside][order] + dc, 0, W - 1)
            out[r, c] = colours[order]
    return out


def label(image: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the top-left corner (white on a dark box); returns a copy."""
    out = np.ascontiguousarray(image.copy())
    scale = max(0.4, out.shape[0] / 500.0)
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(out, (0, 0), (w + 8, h + base + 8), (0, 0, 0), -1)
    cv2.putText(out, text, (4, h + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def stack_panels(panels: list[np.ndarray]) -> np.ndarray:
    """Stack equally wide RGB panels vertically."""
    width = max(p.shape[1] for p in panels)
    padded = [np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0))) for p in panels]
    return np.concatenate(padded, axis=0)
