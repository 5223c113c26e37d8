"""What the direct method needs of a frame: grey-level pyramid, LiDAR points near the view, intensities.

Only points near the starting view and visible from the camera (:func:`visible_from_camera`) are kept.

Both modalities are scaled per frame to ``[0, 1]`` by robust percentiles (the image by its
1st-99th grey-level percentiles, the scan by its 99th intensity percentile), so frames of
different exposure or a LiDAR with another intensity scale share one joint histogram.
(Rank-normalising them instead, which flattens both marginals, gave a visibly weaker and
flatter pitch minimum on the KITTI raw frames.)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dxq_lightning.calibration.direct.edges import depth_edge_points, scanner_neighbours
from dxq_lightning.calibration.direct.gradients import lidar_intensity_gradients
from dxq_lightning.data.frame import Frame
from dxq_lightning.geometry.numpy_projection import project_numpy

NEAR_CUT_M = 1.0
"""The direct method leaves out points nearer than this (metres along the optical axis): a tiny pose
change moves them many pixels. A choice of the objective, on top of the projection's own
:data:`~dxq_lightning.geometry.MIN_DEPTH` (0.1 m, in front of the camera at all)."""
VIEW_MARGIN = 0.25
"""Keep points landing within this fraction of the image size outside it (the start is off)."""
OCCLUSION_CELL_PX = 8
"""Points sharing an image cell of this size with a clearly nearer point are hidden from the camera."""
MIN_GREY_STD = 1.0
"""Grey-level standard deviation (of 255) below which an image counts as constant."""
GRADIENT_NEIGHBOURS = 8
"""Scanner-grid neighbours (own ring and the rings next to it) that a point's intensity gradient is fitted to."""


class DirectInputError(ValueError):
    """A frame the direct method cannot use; the message names the frame and what is wrong."""


@dataclass
class FrameView:
    """One frame prepared for the objective.

    Attributes:
        frame_id: the frame's id (for messages).
        points: ``(N, 3)`` float64 LiDAR points near the camera view under ``T_start``.
        intensity: ``(N,)`` float64 intensities scaled to ``[0, 1]``.
        T_start: ``(4, 4)`` the frame's starting extrinsic.
        K: ``(3, 3)`` intrinsics of the full-resolution image.
        pyramid: grey images ``(H_l, W_l)`` float32 in ``[0, 1]``, level 0 full
            resolution, each next level half the size (``cv2.pyrDown``: Gaussian blur + decimate).
        in_view: points landing inside the image under ``T_start``.
        edge: ``(N,)`` bool, foreground points of LiDAR depth discontinuities.
        gradient: ``(N, 2)`` image-plane intensity gradient per full-resolution pixel under
            ``T_start`` (:func:`~dxq_lightning.calibration.direct.gradients.lidar_intensity_gradients`).
    """

    frame_id: str
    points: np.ndarray
    intensity: np.ndarray
    T_start: np.ndarray
    K: np.ndarray
    pyramid: list[np.ndarray]
    in_view: int
    edge: np.ndarray
    gradient: np.ndarray

    def intrinsics(self, level: int) -> np.ndarray:
        """``(3, 3)`` intrinsics of pyramid level ``level`` (pixel centres at integers)."""
        s = 0.5**level
        S = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1.0]])
        return S @ self.K


def robust_unit_scale(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """``values`` mapped linearly so that their ``low``/``high`` percentiles become 0/1, clipped."""
    lo, hi = np.percentile(values, [low, high]) if low > 0 else (0.0, np.percentile(values, high))
    return np.clip((values - lo) / max(hi - lo, 1e-9), 0.0, 1.0)


def grey_pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """Grey pyramid of an ``(H, W, 3)`` uint8 RGB image, ``levels`` float32 images in ``[0, 1]``."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    lo, hi = np.percentile(grey, [1, 99])
    grey = np.clip((grey - lo) / max(hi - lo, 1.0), 0.0, 1.0)
    out = [grey]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def _within(uv: np.ndarray, z: np.ndarray, W: int, H: int, margin_u: float, margin_v: float) -> np.ndarray:
    """``(N,)`` bool: beyond :data:`NEAR_CUT_M` and inside the image grown by the margins."""
    u, v = uv[:, 0], uv[:, 1]
    in_u = (u >= -margin_u) & (u <= W - 1 + margin_u)
    return (z > NEAR_CUT_M) & in_u & (v >= -margin_v) & (v <= H - 1 + margin_v)


def visible_from_camera(uv: np.ndarray, z: np.ndarray, cell: int = OCCLUSION_CELL_PX) -> np.ndarray:
    """``(N,)`` bool: the point is not hidden behind a nearer one of the same ``cell`` x ``cell`` image cell.

    The LiDAR sees around objects that the camera, a few decimetres away, cannot: such points project
    onto the occluding object and blur both terms. Visibility depends on where the camera is, not on
    its rotation, so the start's check holds for the whole search.

    Args:
        uv: ``(N, 2)`` pixel coordinates; z: ``(N,)`` depths along the optical axis.
    """
    cu, cv = np.floor(uv[:, 0] / cell).astype(np.int64), np.floor(uv[:, 1] / cell).astype(np.int64)
    cu -= cu.min(initial=0)
    cv -= cv.min(initial=0)
    key = cv * (int(cu.max(initial=0)) + 1) + cu
    nearest = np.full(int(key.max(initial=0)) + 1, np.inf)
    np.minimum.at(nearest, key, z)
    return z <= nearest[key] * 1.05 + 0.3  # 5 % + 30 cm: a surface's own spread within a cell


def prepare_view(frame: Frame, T_start: np.ndarray, levels: int = 4) -> FrameView:
    """Check a frame and prepare it for :class:`~dxq_lightning.calibration.direct.objective.JointObjective`.

    Raises:
        DirectInputError: no LiDAR point lands in the image under ``T_start``, the image is
            constant, or every intensity of the points in view is the same (e.g. all zero).
    """
    H, W = frame.image_size
    name = f"frame {frame.frame_id}"
    xyz = frame.points[:, :3].astype(np.float64)
    uv, z, _ = project_numpy(xyz, T_start, frame.K)
    inside = _within(uv, z, W, H, 0.0, 0.0)
    in_view = int(inside.sum())
    if in_view == 0:
        raise DirectInputError(
            f"{name}: no LiDAR points in view (none lands inside the image under the starting extrinsic)"
        )
    grey_std = float(cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY).std())
    if grey_std < MIN_GREY_STD:
        raise DirectInputError(
            f"{name}: the camera image is constant (grey-level std {grey_std:.2f}); "
            "nothing to match the scan to"
        )
    intensity = frame.points[:, 3].astype(np.float64)
    if np.ptp(intensity[inside]) <= 0:
        raise DirectInputError(
            f"{name}: every LiDAR intensity in view is {intensity[inside][0]:g}; "
            "the scan has no reflectivity to match"
        )
    near = _within(uv, z, W, H, VIEW_MARGIN * W, VIEW_MARGIN * H)
    near[near] = visible_from_camera(uv[near], z[near])
    points = xyz[near]
    scaled = robust_unit_scale(intensity[near], 0.0, 99.0)
    return FrameView(
        frame_id=str(frame.frame_id),
        points=points,
        intensity=scaled,
        T_start=np.asarray(T_start, dtype=np.float64),
        K=frame.K.copy(),
        pyramid=grey_pyramid(frame.image, levels),
        in_view=in_view,
        edge=depth_edge_points(points),
        gradient=lidar_intensity_gradients(
            points, scaled, T_start, frame.K, scanner_neighbours(points, GRADIENT_NEIGHBOURS, elevation_weight=1.0)
        ),
    )
