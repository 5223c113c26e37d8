"""The record every frame source yields."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frame:
    """One synchronised camera image and LiDAR scan with its calibration.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        points: ``(N, 4)`` float32 ``x, y, z, intensity`` in the LiDAR frame.
        K: ``(3, 3)`` float64 intrinsics of the (rectified) image.
        T_cam_lidar: ``(4, 4)`` float64 mapping LiDAR points into the (rectified) camera frame.
        frame_id: identifier unique within its source (e.g. ``"00/000123"``).
        camera: camera name in the source's own terms (``"image_2"``, ``"image_00"`` ...).
    """

    image: np.ndarray
    points: np.ndarray
    K: np.ndarray
    T_cam_lidar: np.ndarray
    frame_id: str
    camera: str

    def __post_init__(self) -> None:
        if self.image.ndim != 3 or self.image.shape[2] != 3 or self.image.dtype != np.uint8:
            raise ValueError(
                f"Frame {self.frame_id}: image must be (H, W, 3) uint8, "
                f"got {self.image.shape} {self.image.dtype}"
            )
        if self.points.ndim != 2 or self.points.shape[1] != 4:
            raise ValueError(f"Frame {self.frame_id}: points must be (N, 4), got {self.points.shape}")
        if self.K.shape != (3, 3) or self.T_cam_lidar.shape != (4, 4):
            raise ValueError(
                f"Frame {self.frame_id}: K must be (3, 3) and T_cam_lidar (4, 4), "
                f"got {self.K.shape} and {self.T_cam_lidar.shape}"
            )
        self.points = np.ascontiguousarray(self.points, dtype=np.float32)
        self.K = np.asarray(self.K, dtype=np.float64)
        self.T_cam_lidar = np.asarray(self.T_cam_lidar, dtype=np.float64)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return int(self.image.shape[0]), int(self.image.shape[1])
