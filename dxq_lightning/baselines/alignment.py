"""Targetless scores of how well a candidate extrinsic aligns a LiDAR scan with its image.

Both scores work on a :class:`~dxq_lightning.data.frame.Frame` and a candidate
``T_cam_lidar`` ``(4, 4)``, with NumPy and OpenCV on the CPU, and both are
*higher = better aligned*:

- :func:`mutual_information`: MI between LiDAR intensity and image grey level at the
  projected points (Pandey et al., "Automatic targetless extrinsic calibration of a 3D
  lidar and camera by maximizing mutual information", AAAI 2012).
- :func:`edge_alignment_score`: minus the mean distance, in pixels, from projected
  LiDAR depth-discontinuity points to the nearest Canny edge (truncated).

They are sanity checks of a calibration (and of a reader's geometry), not the learned
method. On vegetation-heavy scenes (KITTI-360 here) Canny fires on every leaf and the
edge score loses its discrimination while MI keeps it; ``tests/test_baselines_alignment.py``
records what is measured on the shared frames.

:func:`rotate_extrinsic` and :func:`rotated_extrinsics` build the rotated calibrations
such checks compare against. :func:`project_lidar` is the one projection used here
(:func:`~dxq_lightning.geometry.numpy_projection.project_numpy`, NumPy on the CPU).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from dxq_lightning.data.frame import Frame
from dxq_lightning.geometry.numpy_projection import nearest_pixels_numpy, project_numpy
from dxq_lightning.geometry.projection import MIN_DEPTH

AXES = {"x": 0, "y": 1, "z": 2}


class Projection(NamedTuple):
    """The points of a scan that land inside the image.

    Attributes:
        uv: ``(M, 2)`` float64 pixel coordinates, pixel centres at integers.
        pixel: ``(M, 2)`` int64 ``(col, row)`` of the nearest pixel centre.
        depth: ``(M,)`` float64 camera-frame z.
        index: ``(M,)`` int64 row of each point in the scan.
    """

    uv: np.ndarray
    pixel: np.ndarray
    depth: np.ndarray
    index: np.ndarray


def project_lidar(
    points: np.ndarray,
    T_cam_lidar: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    min_depth: float = MIN_DEPTH,
) -> Projection:
    """Project LiDAR points with a pinhole camera and keep those inside the image.

    A point is kept when its camera ``z > min_depth`` and its nearest pixel centre
    ``floor(uv + 0.5)`` lies in ``[0, W) x [0, H)`` (the rule of
    :func:`dxq_lightning.geometry.pixel_indices`).

    Args:
        points: ``(N, 3)`` or ``(N, 4)`` LiDAR points (a 4th column is ignored).
        T_cam_lidar: ``(4, 4)`` LiDAR-to-camera transform.
        K: ``(3, 3)`` intrinsics, last row ``(0, 0, 1)``.
        image_size: ``(H, W)``.
        min_depth: nearest depth in metres still projected.

    Returns:
        :class:`Projection` of the ``M`` points inside the image.
    """
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if T.shape != (4, 4) or K.shape != (3, 3):
        raise ValueError(f"T_cam_lidar must be (4, 4) and K (3, 3), got {T.shape} and {K.shape}")
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"K's last row must be (0, 0, 1), got {K[2].tolist()}")
    return _project(_columns(points), T, K, image_size, min_depth)


def _columns(points: np.ndarray) -> np.ndarray:
    """``(N, >=3)`` points -> ``(N, 3)`` float64 (the layout :func:`_project` works in)."""
    return np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)


def _project(
    xyz: np.ndarray, T: np.ndarray, K: np.ndarray, image_size: tuple[int, int], min_depth: float
) -> Projection:
    uv, z, front = project_numpy(xyz, T, K, min_depth)
    pixel, inside = nearest_pixels_numpy(uv, *image_size)
    keep = np.flatnonzero(front & inside)
    return Projection(uv=uv[keep], pixel=pixel[keep], depth=z[keep], index=keep)


def grey_image(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(H, W)`` uint8 grey (OpenCV's BT.601 weights)."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _mutual_information(a: np.ndarray, b: np.ndarray, bins: int) -> float:
    """MI in nats of two integer label arrays in ``[0, bins)``, from their joint histogram."""
    if a.size == 0:
        return 0.0
    joint = np.bincount(a * bins + b, minlength=bins * bins).reshape(bins, bins).astype(np.float64)
    joint /= joint.sum()
    pa = joint.sum(axis=1, keepdims=True)
    pb = joint.sum(axis=0, keepdims=True)
    nz = joint > 0
    return float(np.sum(joint[nz] * np.log(joint[nz] / (pa @ pb)[nz])))


def _candidates(T_cam_lidar: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(B, 4, 4)`` stack of candidates and whether a single ``(4, 4)`` was given."""
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    if T.shape == (4, 4):
        return T[None], True
    if T.ndim == 3 and T.shape[1:] == (4, 4):
        return T, False
    raise ValueError(f"T_cam_lidar must be (4, 4) or (B, 4, 4), got {T.shape}")


def mutual_information(frame: Frame, T_cam_lidar: np.ndarray, bins: int = 32) -> float | np.ndarray:
    """Mutual information between LiDAR intensity and image grey level (higher = better).

    The points inside the image are paired with the grey level of their nearest pixel;
    both are quantised into ``bins`` equal bins (grey over ``[0, 256)``, intensity over
    ``[0, max intensity of the whole scan]``, so the binning does not depend on the
    candidate) and MI is computed, in nats, from the joint histogram.

    Args:
        frame: the image and scan (its own ``T_cam_lidar`` is not used).
        T_cam_lidar: ``(4, 4)`` candidate extrinsic, or ``(B, 4, 4)`` candidates scored
            against the same frame (the per-frame work is done once).
        bins: histogram bins per variable.

    Returns:
        MI ``>= 0`` (a float, or ``(B,)`` for a stack); 0 when no point lands inside the image.
    """
    if bins < 2:
        raise ValueError(f"bins must be >= 2, got {bins}")
    candidates, single = _candidates(T_cam_lidar)
    grey_bin = (grey_image(frame.image).astype(np.int64) * bins) // 256
    intensity = frame.points[:, 3].astype(np.float64)
    top = float(intensity.max()) if intensity.size else 0.0
    scores = np.zeros(len(candidates))
    if top > 0.0:
        intensity_bin = np.clip((intensity / top * bins).astype(np.int64), 0, bins - 1)
        xyz = _columns(frame.points)
        for b, T in enumerate(candidates):
            proj = _project(xyz, T, frame.K, frame.image_size, MIN_DEPTH)
            scores[b] = _mutual_information(
                intensity_bin[proj.index], grey_bin[proj.pixel[:, 1], proj.pixel[:, 0]], bins
            )
    return float(scores[0]) if single else scores


def edge_distance_map(image: np.ndarray, low: int = 50, high: int = 150) -> np.ndarray:
    """Distance in pixels from every pixel to the nearest Canny edge of the image.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        low: Canny's lower hysteresis threshold.
        high: Canny's upper hysteresis threshold.

    Returns:
        ``(H, W)`` float32, 0 on edges (a huge value everywhere if there is no edge).
    """
    edges = cv2.Canny(cv2.GaussianBlur(grey_image(image), (5, 5), 1.0), low, high)
    return cv2.distanceTransform(np.where(edges > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)


def depth_discontinuities(points: np.ndarray, min_jump: float = 0.5) -> np.ndarray:
    """Indices of scan points on the near side of a range jump.

    A KITTI scan is stored in firing order, so consecutive rows are neighbours along a
    scan line. Point ``i`` is an edge point when a neighbour (``i - 1`` or ``i + 1``)
    is more than ``min_jump`` metres farther away: the near side of a jump is the
    silhouette that an image edge should coincide with.

    Args:
        points: ``(N, 3)`` or ``(N, 4)`` LiDAR points in firing order.
        min_jump: range difference in metres that counts as a discontinuity.

    Returns:
        ``(E,)`` int64 indices into ``points``.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    r = np.sqrt(np.einsum("ij,ij->i", xyz, xyz))
    if r.size < 2:
        return np.zeros(0, dtype=np.int64)
    jump = np.zeros_like(r)
    step = np.diff(r)  # r[i+1] - r[i]
    jump[:-1] = np.maximum(jump[:-1], step)  # the next point is farther
    jump[1:] = np.maximum(jump[1:], -step)  # the previous point is farther
    return np.nonzero(jump > min_jump)[0]


def edge_alignment_score(
    frame: Frame,
    T_cam_lidar: np.ndarray,
    max_distance: float = 20.0,
    min_jump: float = 0.5,
    distance_map: np.ndarray | None = None,
) -> float | np.ndarray:
    """Minus the mean distance from LiDAR edge points to image edges (higher = better).

    LiDAR edge points are :func:`depth_discontinuities`; each one projected inside the
    image contributes ``min(D(pixel), max_distance)``, where ``D`` is
    :func:`edge_distance_map`. A perfect alignment scores 0, the worst
    ``-max_distance`` (also returned when no edge point lands in the image).

    Args:
        frame: the image and scan (its own ``T_cam_lidar`` is not used).
        T_cam_lidar: ``(4, 4)`` candidate extrinsic, or ``(B, 4, 4)`` candidates scored
            against the same frame (Canny and the discontinuities are computed once).
        max_distance: truncation in pixels, so that a few points on textureless
            surfaces do not dominate.
        min_jump: range jump in metres for a LiDAR edge point.
        distance_map: precomputed :func:`edge_distance_map` of ``frame.image``.

    Returns:
        Score in ``[-max_distance, 0]`` (a float, or ``(B,)`` for a stack).
    """
    candidates, single = _candidates(T_cam_lidar)
    if distance_map is None:
        distance_map = edge_distance_map(frame.image)
    xyz = _columns(frame.points[depth_discontinuities(frame.points, min_jump)])
    scores = np.full(len(candidates), -float(max_distance))
    for b, T in enumerate(candidates):
        proj = _project(xyz, T, frame.K, frame.image_size, MIN_DEPTH)
        if proj.index.size:
            d = distance_map[proj.pixel[:, 1], proj.pixel[:, 0]].astype(np.float64)
            scores[b] = -float(np.minimum(d, max_distance).mean())
    return float(scores[0]) if single else scores


def axis_rotation(axis: str | int, degrees: float) -> np.ndarray:
    """``(3, 3)`` right-handed rotation by ``degrees`` about the ``x``, ``y`` or ``z`` axis (or 0, 1, 2)."""
    i = AXES.get(axis, -1) if isinstance(axis, str) else int(axis)
    if i not in (0, 1, 2):
        raise ValueError(f"axis must be 'x', 'y', 'z' or 0, 1, 2; got {axis!r}")
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    R = np.eye(3)
    R[j, j], R[j, k], R[k, j], R[k, k] = c, -s, s, c
    return R


def rotate_extrinsic(T_cam_lidar: np.ndarray, axis: str | int, degrees: float) -> np.ndarray:
    """Rotate an extrinsic about a camera-frame axis through the camera centre.

    ``T' = [[R_axis, 0], [0, 1]] @ T``: the whole scene, as the camera sees it, turns by
    ``degrees`` (x: pitch-like tilt, y: pan, z: roll about the optical axis).

    Args:
        T_cam_lidar: ``(4, 4)``.
        axis: ``"x"``, ``"y"``, ``"z"`` (camera frame) or 0, 1, 2.
        degrees: signed angle.

    Returns:
        ``(4, 4)`` float64.
    """
    R = np.eye(4)
    R[:3, :3] = axis_rotation(axis, degrees)
    return R @ np.asarray(T_cam_lidar, dtype=np.float64)


def rotated_extrinsics(T_cam_lidar: np.ndarray, degrees: float = 2.0) -> dict[str, np.ndarray]:
    """The six ``±degrees`` rotations of :func:`rotate_extrinsic`, keyed ``"+x"``, ``"-x"`` ... ``"-z"``."""
    return {
        f"{name}{axis}": rotate_extrinsic(T_cam_lidar, axis, sign * degrees)
        for axis in "xyz"
        for name, sign in (("+", 1.0), ("-", -1.0))
    }


__all__ = [
    "Projection",
    "axis_rotation",
    "depth_discontinuities",
    "edge_alignment_score",
    "edge_distance_map",
    "grey_image",
    "mutual_information",
    "project_lidar",
    "rotate_extrinsic",
    "rotated_extrinsics",
]
