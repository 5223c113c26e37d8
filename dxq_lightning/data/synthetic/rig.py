"""A KITTI-like camera + LiDAR rig with a small random variation per frame.

The nominal rig is KITTI's left colour camera (``image_2``) and Velodyne HDL-64E:
focal length 721.5377 px at 1242 px width (the field of view is kept at any image
size), principal point (609.56, 172.85) scaled with the image, camera centre 0.27 m
ahead of, 0.06 m left of and 0.07 m below the LiDAR, axes permuted from LiDAR
(x forward, y left, z up) to camera (x right, y down, z forward). Each frame varies K
by about 1 % and the extrinsic by a few centimetres and about a degree, so that no
model can memorise a single ``T_gt``.

Values are rounded to the 13 significant digits of KITTI's calibration files
(``%.12e``), so that a frame written to disk reads back bit-identical.
"""

from __future__ import annotations

import math

import numpy as np

KITTI_WIDTH, KITTI_HEIGHT = 1242, 375
KITTI_FOCAL = 721.5377
KITTI_PRINCIPAL = (609.5593, 172.854)

CAMERA_CENTER_IN_LIDAR = np.array([0.27, 0.06, -0.072])
"""Nominal camera centre in the LiDAR frame (metres), from KITTI's object calibration."""

AXES_CAM_FROM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward)."""


def round_to_calib_precision(values: np.ndarray) -> np.ndarray:
    """Round to the values a ``%.12e`` calibration text reads back as."""
    flat = np.asarray(values, np.float64).ravel()
    return np.array([float(f"{v:.12e}") for v in flat]).reshape(np.shape(values))


def kitti_intrinsics(image_size: tuple[int, int], rng: np.random.Generator | None = None) -> np.ndarray:
    """KITTI-like ``K`` for an image of ``(H, W)`` pixels, optionally varied.

    The focal length scales with the width (square pixels), the principal point with
    the image; a generator adds ``N(0, 0.8 %)`` to the focal length (KITTI's recording
    days span 707-721 px) and ``N(0, 2 px)`` (at KITTI size) to the principal point.

    Args:
        image_size: ``(H, W)``.
        rng: variation source; ``None`` gives the nominal rig.

    Returns:
        ``(3, 3)`` float64.
    """
    H, W = image_size
    scale = W / KITTI_WIDTH
    f = KITTI_FOCAL * scale
    cx, cy = KITTI_PRINCIPAL[0] * scale, KITTI_PRINCIPAL[1] * H / KITTI_HEIGHT
    if rng is not None:
        f *= 1.0 + float(np.clip(rng.normal(0.0, 0.008), -0.02, 0.02))
        cx += float(np.clip(rng.normal(0.0, 2.0), -5.0, 5.0)) * scale
        cy += float(np.clip(rng.normal(0.0, 2.0), -5.0, 5.0)) * scale
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return round_to_calib_precision(K)


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


RIG_ROTATION_DEG = 0.6
"""Default spread (one standard deviation per axis, degrees) of the true camera rotation about the
nominal rig: KITTI's recording days differ by about this much."""


def kitti_extrinsic(
    rng: np.random.Generator | None = None, rotation_deg: float = RIG_ROTATION_DEG
) -> np.ndarray:
    """KITTI-like ``T_cam_lidar``, optionally varied.

    A generator turns the camera about the LiDAR-frame axes by ``N(0, rotation_deg)`` each
    (clipped to 2.5 standard deviations: 1.5 deg by default) and moves its centre by
    ``N(0, 1.5 cm)`` per axis (clipped to 4 cm).

    Args:
        rng: variation source; ``None`` gives the nominal rig.
        rotation_deg: spread of the rotation about the nominal rig (:data:`RIG_ROTATION_DEG`).

    Returns:
        ``(4, 4)`` float64 mapping LiDAR points into the camera frame.
    """
    R_lidar_cam = AXES_CAM_FROM_LIDAR.T
    center = CAMERA_CENTER_IN_LIDAR.copy()
    if rng is not None:
        angles = np.radians(
            np.clip(rng.normal(0.0, rotation_deg, 3), -2.5 * rotation_deg, 2.5 * rotation_deg)
        )
        R_lidar_cam = _rotation(*angles) @ R_lidar_cam
        center = center + np.clip(rng.normal(0.0, 0.015, 3), -0.04, 0.04)
    T = np.eye(4)
    T[:3, :3] = R_lidar_cam.T
    T[:3, 3] = -R_lidar_cam.T @ center
    return round_to_calib_precision(T)
