"""The network's input size for a camera (its own aspect at a pixel budget), frame sizes read cheaply, and the resize.

The network is fully convolutional, so it can see every camera whole: a 16:9 image at the same
cost as KITTI's 3.3:1, instead of a fixed 832 x 256 crop that drops most of its rows.
:func:`network_image_size` picks the size; :func:`frame_image_size` finds a frame's image size
without decoding the image where the source allows it (a PNG's header), so that a sampler can
group a data set by size before reading it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

DEFAULT_PIXEL_BUDGET = 256 * 832
"""Network input pixels of the shipped model (256 x 832)."""

MIN_PIXEL_BUDGET = 64 * 64
MAX_PIXEL_BUDGET = 1920 * 1200

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_pixel_budget(pixel_budget: int, name: str = "pixel_budget") -> int:
    """``pixel_budget`` as an int, or a ValueError naming ``name``."""
    if isinstance(pixel_budget, bool) or not isinstance(pixel_budget, int):
        raise ValueError(f"{name}: must be an integer number of pixels, got {pixel_budget!r}")
    if not MIN_PIXEL_BUDGET <= pixel_budget <= MAX_PIXEL_BUDGET:
        raise ValueError(f"{name}: must be within [{MIN_PIXEL_BUDGET}, {MAX_PIXEL_BUDGET}], got {pixel_budget}")
    return pixel_budget


def network_image_size(height: int, width: int, pixel_budget: int = DEFAULT_PIXEL_BUDGET) -> tuple[int, int]:
    """``(H, W)``, multiples of 8, with the aspect of a ``height x width`` image and about ``pixel_budget`` pixels.

    ``H = 8 round(sqrt(budget / aspect) / 8)`` and ``W = 8 round(H aspect / 8)``: the aspect is kept
    to within half a cell of 8 pixels, which :func:`resize_to_cover`
    crops (a few pixels, never rows of the scene).
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {height} x {width}")
    check_pixel_budget(int(pixel_budget))
    aspect = width / height
    H = max(8, int(round(math.sqrt(pixel_budget / aspect) / 8.0)) * 8)
    W = max(8, int(round(H * aspect / 8.0)) * 8)
    return H, W


def png_size(path: str | Path) -> tuple[int, int] | None:
    """``(H, W)`` from a PNG file's header, or None if it is not a PNG (the image is not decoded)."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", head[16:24])
    return int(height), int(width)


def frame_image_size(source: Sequence, index: int) -> tuple[int, int]:
    """``(H, W)`` of frame ``index``'s image, as cheaply as the source allows.

    In order: the source's own ``image_size_of(index)`` (synthetic scenes draw only the rig), the
    PNG header of its image file (readers with ``paths(index)``), else the decoded frame.
    """
    size_of = getattr(source, "image_size_of", None)
    if callable(size_of):
        return tuple(int(s) for s in size_of(index))  # type: ignore[return-value]
    paths = getattr(source, "paths", None)
    if callable(paths):
        image_path = Path(paths(index)[0])
        size = png_size(image_path) if image_path.suffix.lower() == ".png" else None
        if size is None:
            image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
            if image is not None:
                size = image.shape[:2]
        if size is not None:
            return int(size[0]), int(size[1])
    return tuple(int(s) for s in source[index].image.shape[:2])  # type: ignore[return-value]


def resize_to_cover(image: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Scale an image so it covers ``size`` and centre-crop it; adjust K to match.

    Pixel centres sit at integer coordinates, so a scale ``s`` maps ``u -> (u + 0.5) s - 0.5``
    (OpenCV's resize convention) and a crop of ``c`` pixels shifts ``u -> u - c``.

    Args:
        image: ``(h, w, 3)`` uint8.
        K: ``(3, 3)`` intrinsics of ``image``.
        size: target ``(H, W)``.

    Returns:
        The ``(H, W, 3)`` image and its ``(3, 3)`` intrinsics.
    """
    H, W = size
    h, w = image.shape[:2]
    scale = max(H / h, W / w)
    new_w, new_h = max(W, round(w * scale)), max(H, round(h * scale))
    if (new_h, new_w) != (h, w):
        interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (new_w, new_h), interpolation=interpolation)
    sx, sy = new_w / w, new_h / h
    x0, y0 = (new_w - W) // 2, (new_h - H) // 2
    image = image[y0 : y0 + H, x0 : x0 + W]
    K = K.copy()
    K[0, 0], K[0, 1], K[1, 1] = K[0, 0] * sx, K[0, 1] * sx, K[1, 1] * sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5 - x0
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5 - y0
    return np.ascontiguousarray(image), K
