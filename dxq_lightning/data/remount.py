"""Virtual re-mounting: a training frame as its camera would see it turned about its own centre.

A camera turned by a rotation ``R`` about its optical centre sees the same rays, so its image is an
exact homography of the original one, ``H = K R K^-1``, with no parallax and no depth needed, and its
extrinsic becomes ``R @ T_cam_lidar``. A frame of a real rig re-mounted this way is a real image and a
real scan with a mount that rig never had: real frames can then teach many mounts instead of one
(``data.remount_deg``). Pixels that the turned camera sees outside the original image are black.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

from dxq_lightning.geometry import euler_to_matrix

__all__ = ["camera_rotation", "random_camera_rotation", "remount"]


def camera_rotation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """``(3, 3)`` rotation of the camera frame (x right, y down, z forward).

    Roll turns about the optical axis (z), pitch about the image's horizontal axis (x; positive: the
    view moves down), yaw about its vertical axis (y): :func:`~dxq_lightning.geometry.euler_to_matrix`
    of the angles about x, y, z, ``Rz(roll) @ Ry(yaw) @ Rx(pitch)``.
    """
    about_xyz = torch.deg2rad(torch.tensor([[pitch_deg, yaw_deg, roll_deg]], dtype=torch.float64))
    return euler_to_matrix(about_xyz)[0].numpy()


def random_camera_rotation(max_deg: Sequence[float], generator: torch.Generator | None = None) -> np.ndarray:
    """``(3, 3)`` :func:`camera_rotation` with roll, pitch, yaw uniform in ``[-max, max]`` degrees each.

    Drawn from torch's RNG (seeded per DataLoader worker by PyTorch), like the training perturbations.
    """
    unit = torch.rand(3, dtype=torch.float64, generator=generator) * 2.0 - 1.0
    roll, pitch, yaw = (unit.numpy() * np.asarray(max_deg, dtype=np.float64)).tolist()
    return camera_rotation(roll, pitch, yaw)


def remount(
    image: np.ndarray, K: np.ndarray, T_cam_lidar: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The frame seen by the camera turned by ``R``: ``(image', T_cam'_lidar)``; ``K`` is unchanged.

    Args:
        image: ``(H, W, 3)`` uint8 (any dtype cv2 warps).
        K: ``(3, 3)`` intrinsics of ``image``.
        T_cam_lidar: ``(4, 4)`` LiDAR -> camera.
        R: ``(3, 3)`` rotation of the camera frame, ``p_cam' = R @ p_cam``.

    Returns:
        ``(H, W, 3)`` the warped image (black where the turned camera looks outside the original one)
        and ``(4, 4)`` ``R @ T_cam_lidar``.
    """
    K = np.asarray(K, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    homography = K @ R @ np.linalg.inv(K)  # original pixel -> pixel of the turned camera
    H, W = image.shape[:2]
    warped = cv2.warpPerspective(
        image, homography, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    turn = np.eye(4)
    turn[:3, :3] = R
    return warped, turn @ np.asarray(T_cam_lidar, dtype=np.float64)
