"""Pictures for people: LiDAR points over images, colour maps and colour bars, labelled panels.

NumPy/OpenCV on ``uint8`` arrays (Matplotlib's colour maps), so the same drawings serve TensorBoard panels,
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


DEPTH_COLORMAP = "turbo_r"
"""Matplotlib colour map of depth: reversed turbo, so near points are red and far ones blue."""
BAR_HEIGHT = 64
BAR_RAMP_ROWS = range(22, 42)


def depth_range(depth: np.ndarray) -> tuple[float, float]:
    """The colour range of depths: their 2nd to 98th percentile, widened to whole metres (at least 1 m).

    Args:
        depth: ``(N,)`` depths in metres of the points in view.

    Returns:
        ``(vmin, vmax)`` in metres, ``1 <= vmin < vmax``.
    """
    depth = np.asarray(depth, dtype=np.float64)
    depth = depth[np.isfinite(depth)]
    if not depth.size:
        return 1.0, 2.0
    lo = max(1.0, float(np.floor(np.percentile(depth, 2))))
    hi = float(np.ceil(np.percentile(depth, 98)))
    return lo, max(hi, lo + 1.0)


def colour_fraction(values: np.ndarray, vmin: float, vmax: float, log: bool = False) -> np.ndarray:
    """``(N,)`` scalars to their place in ``[0, 1]`` between ``vmin`` and ``vmax``, clipped (``log``: by ratios)."""
    values = np.asarray(values, dtype=np.float64)
    if log:  # vmin > 0: equal ratios get equal colour steps (2 -> 4 m as much as 20 -> 40 m)
        values, vmin, vmax = np.log(np.maximum(values, 1e-12)), np.log(vmin), np.log(vmax)
    return np.nan_to_num(np.clip((values - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0), nan=0.0)


def colormap_colours(
    values: np.ndarray, vmin: float, vmax: float, name: str = DEPTH_COLORMAP, log: bool = False
) -> np.ndarray:
    """``(N,)`` scalars to ``(N, 3)`` uint8 RGB through a Matplotlib colour map (:func:`colour_fraction`)."""
    from matplotlib import colormaps

    rgba = colormaps[name](colour_fraction(values, vmin, vmax, log))
    return np.round(np.asarray(rgba)[..., :3] * 255).astype(np.uint8)


def draw_points(image: np.ndarray, uv: np.ndarray, colours: np.ndarray, size: int = 2) -> np.ndarray:
    """Draw ``size`` x ``size`` pixel squares at ``uv`` on a copy of ``image``, later points on top.

    Args:
        image: ``(H, W, 3)`` uint8 RGB, drawn on undimmed.
        uv: ``(N, 2)`` pixel coordinates (pixel centres at integers; points outside are skipped).
        colours: ``(N, 3)`` uint8 RGB.
        size: side of each square in pixels (1: a single pixel).

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    out = image.copy()
    H, W = out.shape[:2]
    finite = np.isfinite(uv).all(axis=1)
    cols = np.floor(uv[finite, 0] + 0.5).astype(np.int64)
    rows = np.floor(uv[finite, 1] + 0.5).astype(np.int64)
    colours = colours[finite]
    for dr in range(-(size // 2), size - size // 2):
        for dc in range(-(size // 2), size - size // 2):
            r, c = rows + dr, cols + dc
            inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            out[r[inside], c[inside]] = colours[inside]
    return out


def _ticks(vmin: float, vmax: float, log: bool) -> list[float]:
    if not log:
        from matplotlib.ticker import MaxNLocator

        return [float(t) for t in MaxNLocator(nbins=8).tick_values(vmin, vmax) if vmin <= t <= vmax]
    decades = range(int(np.floor(np.log10(vmin))), int(np.ceil(np.log10(vmax))) + 1)
    return [m * 10.0**d for d in decades for m in (1, 2, 3, 5) if vmin <= m * 10.0**d <= vmax]


def colour_bar(
    width: int, vmin: float, vmax: float, title: str, name: str = DEPTH_COLORMAP, log: bool = False
) -> np.ndarray:
    """A horizontal colour bar: a title line, the ramp (``vmin`` at the left, ``vmax`` at the right), ticks.

    Returns:
        ``(BAR_HEIGHT, width, 3)`` uint8 RGB; rows ``BAR_RAMP_ROWS`` are the ramp, column ``c`` showing
        the colour of the value whose :func:`colour_fraction` is ``c / (width - 1)``.
    """
    from matplotlib import colormaps

    top, bottom = BAR_RAMP_ROWS.start, BAR_RAMP_ROWS.stop
    out = np.full((BAR_HEIGHT, width, 3), 255, dtype=np.uint8)
    ramp = colormaps[name](np.linspace(0.0, 1.0, width))[:, :3]
    out[top:bottom] = np.round(ramp * 255).astype(np.uint8)[None]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    cv2.putText(out, title, (4, top - 6), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    for tick in _ticks(vmin, vmax, log):
        c = int(round(float(colour_fraction(np.array([tick]), vmin, vmax, log)[0]) * (width - 1)))
        cv2.line(out, (c, bottom), (c, bottom + 4), (0, 0, 0), 1)
        text = f"{tick:g}"
        (w, _), _ = cv2.getTextSize(text, font, scale, 1)
        x = int(np.clip(c - w // 2, 0, width - w))
        cv2.putText(out, text, (x, BAR_HEIGHT - 4), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return out
