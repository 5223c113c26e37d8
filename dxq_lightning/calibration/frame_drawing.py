"""One frame as the report draws it: the camera's own image, the scan and the extrinsics to compare.

The report's figures (:mod:`~dxq_lightning.calibration.overlay`,
:mod:`~dxq_lightning.calibration.edge_view`, :mod:`~dxq_lightning.calibration.zoom_crops`) all
start from a :class:`FrameDrawing` and project its scan with :meth:`FrameDrawing.project`, at the
full resolution of the frame (not the network's resized crop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dxq_lightning.calibration.direct.views import NEAR_CUT_M
from dxq_lightning.geometry.numpy_projection import project_numpy


@dataclass
class Projection:
    """A scan projected through one extrinsic.

    Attributes:
        uv: ``(N, 2)`` pixel coordinates (pixel centres at integers).
        depth: ``(N,)`` depth along the optical axis, metres.
        inside: ``(N,)`` bool, beyond the direct method's near cut
            (:data:`~dxq_lightning.calibration.direct.views.NEAR_CUT_M`) and inside the image.
    """

    uv: np.ndarray
    depth: np.ndarray
    inside: np.ndarray


def project_scan(points: np.ndarray, T: np.ndarray, K: np.ndarray, image_size: tuple[int, int]) -> Projection:
    """``points (N, 3)`` through ``T (4, 4)`` and ``K (3, 3)`` into an image of ``(H, W)``."""
    uv, z, _ = project_numpy(points, np.asarray(T, dtype=np.float64), K)
    H, W = image_size
    u, v = uv[:, 0], uv[:, 1]
    inside = (z > NEAR_CUT_M) & (u > -0.5) & (u < W - 0.5) & (v > -0.5) & (v < H - 0.5)
    return Projection(uv, z, inside)


@dataclass
class FrameDrawing:
    """What the report draws of one frame.

    Attributes:
        title: the frame's id (the figure's heading).
        image: ``(H, W, 3)`` uint8 RGB, the frame's own image at full resolution.
        K: ``(3, 3)`` its intrinsics.
        points: ``(N, 3)`` LiDAR-frame points.
        T_before: ``(4, 4)`` the extrinsic the calibration started from.
        T_after: ``(4, 4)`` the calibrated extrinsic.
        T_truth: ``(4, 4)`` the ground truth, or None (a real rig has none).
        network: the model's per-point uncertainty at the network size
            (:func:`~dxq_lightning.calibration.estimate.frame_views`), or None (``--method mi``).
    """

    title: str
    image: np.ndarray
    K: np.ndarray
    points: np.ndarray
    T_before: np.ndarray
    T_after: np.ndarray
    T_truth: np.ndarray | None = None
    network: dict[str, np.ndarray] | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.image.shape[0]), int(self.image.shape[1])

    def project(self, T: np.ndarray) -> Projection:
        """The scan through ``T (4, 4)``."""
        return project_scan(self.points, T, self.K, self.image_size)

    def poses(self) -> list[tuple[str, np.ndarray]]:
        """``(panel title, T)``: the start, the result and, when known, the ground truth."""
        out = [("before: the start", self.T_before), ("after: the result", self.T_after)]
        if self.T_truth is not None:
            out.append(("ground truth", self.T_truth))
        return out
