"""The gradient-orientation term: LiDAR reflectance edges should run along image edges.

Reflectance edges (lane markings, a kerb, a car's paint against its windows) are painted on
the surface, so, unlike a silhouette, they are the same curve from every viewpoint. At each
LiDAR point, the image-plane gradient of its intensity is compared with the image's grey-level
gradient there. The score is the magnitude-weighted mean ``|cos|`` of the angle between the two
(absolute: a bright marking on a dark road can be dark in the image):

    alignment = sum |g_L . g_I| / sum |g_L| |g_I|

It is 1 when every pair is parallel and about ``2 / pi`` when the orientations are unrelated,
so moving the points into foliage, full of strong gradients of every orientation, lowers it.

- scan side: the intensity gradient of every point is the least-squares plane through its
  neighbours in the scanner's grid (on its own ring and the rings next to it: one ring alone
  fixes only the gradient along it), in the pixel coordinates of the starting projection.
  Neighbours on another surface (a depth gap) are left out, so a silhouette does not make an
  intensity edge. The direction moves with the extrinsic only by the roll error, a few
  degrees, so it is computed once.
- image side: Sobel derivatives of a (slightly blurred) pyramid level, sampled bilinearly.
"""

from __future__ import annotations

import cv2
import numpy as np

MAX_GAP_M = 0.3
"""Neighbours further than this (plus 3 % of the range) in depth are on another surface."""
MIN_NEIGHBOURS = 3
MIN_SPREAD = 0.05
"""The neighbours' pixel offsets must span both image directions: eigenvalue ratio of their scatter."""


def lidar_intensity_gradients(
    points: np.ndarray, intensity: np.ndarray, T: np.ndarray, K: np.ndarray, neighbours: np.ndarray
) -> np.ndarray:
    """Image-plane gradient of the LiDAR intensity at every point, per pixel.

    Args:
        points: ``(N, 3)`` LiDAR-frame points.
        intensity: ``(N,)`` their intensities.
        T: ``(4, 4)`` extrinsic and K: ``(3, 3)`` intrinsics of the projection.
        neighbours: ``(N, k)`` indices of each point's scanner-grid neighbours.

    Returns:
        ``(N, 2)`` ``(dI/du, dI/dv)``; zero where fewer than :data:`MIN_NEIGHBOURS` neighbours
        are on the same surface or their offsets do not span two image directions
        (:data:`MIN_SPREAD`).
    """
    cam = points @ T[:3, :3].T + T[:3, 3]
    uv = (cam @ K.T)[:, :2] / np.maximum(cam[:, 2:3], 1e-6)
    r = np.linalg.norm(points, axis=1)
    d = uv[neighbours] - uv[:, None]  # (N, k, 2)
    dI = intensity[neighbours] - intensity[:, None]  # (N, k)
    w = (np.abs(r[neighbours] - r[:, None]) < MAX_GAP_M + 0.03 * r[:, None]).astype(np.float64)
    A = np.einsum("nk,nki,nkj->nij", w, d, d)  # normal equations of dI ~ d . g
    b = np.einsum("nk,nki,nk->ni", w, d, dI)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    half_trace = 0.5 * (A[:, 0, 0] + A[:, 1, 1])
    spread = np.sqrt(np.maximum(half_trace**2 - det, 0.0))
    # neighbours along one line (a single ring) fix only the gradient along it
    well_posed = half_trace - spread > MIN_SPREAD * (half_trace + spread)
    ok = well_posed & (det > 1e-9) & (w.sum(1) >= MIN_NEIGHBOURS)
    det = np.where(ok, det, 1.0)
    g = np.stack([A[:, 1, 1] * b[:, 0] - A[:, 0, 1] * b[:, 1], A[:, 0, 0] * b[:, 1] - A[:, 0, 1] * b[:, 0]], 1)
    return np.where(ok[:, None], g / det[:, None], 0.0)


def image_gradients(grey: np.ndarray, blur: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(gx, gy)``, each ``(H, W)`` float32: grey-level derivatives per pixel (Sobel / 8).

    Args:
        grey: ``(H, W)`` grey image in ``[0, 1]``.
        blur: Gaussian sigma in pixels applied first (0: none).
    """
    img = grey.astype(np.float32)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return gx, gy


def orientation_alignment(g_lidar: np.ndarray, g_image: np.ndarray) -> tuple[float, float]:
    """``(sum |g_L . g_I|, sum |g_L| |g_I|)`` of ``g_lidar (M, 2)`` and ``g_image (M, 2)``.

    Their ratio is the alignment in ``[0, 1]``; the two sums are returned so that frames can be
    pooled before dividing.
    """
    dot = np.abs((g_lidar * g_image).sum(1)).sum()
    mag = (np.linalg.norm(g_lidar, axis=1) * np.linalg.norm(g_image, axis=1)).sum()
    return float(dot), float(mag)
