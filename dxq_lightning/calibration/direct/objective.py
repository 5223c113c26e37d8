"""The joint objective: information distance between LiDAR intensity and grey level over all frames.

A correction ``D(p)`` in the LiDAR frame, ``p = [tx, ty, tz]`` (metres) ``+ [roll, pitch,
yaw]`` (radians, ``Rz Ry Rx`` as :func:`~dxq_lightning.geometry.euler_to_matrix`), moves
every frame's start to ``T_i = T_start_i @ D(p)``. Every frame's points are projected
through ``T_i``, the image of one pyramid level is sampled bilinearly at them, and all
frames' ``(intensity, grey)`` pairs go into one soft joint histogram. The depth-edge term
(:mod:`~dxq_lightning.calibration.direct.edges`) adds ``edge_weight * (1 - edge contrast)``
and the gradient-orientation term (:mod:`~dxq_lightning.calibration.direct.gradients`)
``gradient_weight * (1 - alignment)``, optionally with near points down-weighted (:func:`range_weight`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dxq_lightning.calibration.direct.histogram import (
    mutual_information,
    normalized_information_distance,
    soft_joint_histogram,
)
from dxq_lightning.calibration.direct.edges import edge_score_map
from dxq_lightning.calibration.direct.gradients import image_gradients, orientation_alignment
from dxq_lightning.calibration.direct.views import NEAR_CUT_M, FrameView
from dxq_lightning.geometry.numpy_projection import project_numpy

MEASURES = ("nid", "mi")
BACKGROUND_STEP = 8
"""Every 8th non-edge point is enough for the background edge score."""
GRADIENT_QUANTILE = 50.0
"""The gradient term uses a frame's points whose intensity gradient is above this percentile."""


def correction_matrix(p: np.ndarray) -> np.ndarray:
    """``(4, 4)`` ``D = [[Rz(yaw) Ry(pitch) Rx(roll), t], [0, 1]]`` from ``p (6,)`` (m, rad)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(p[3:]), np.sin(p[3:])
    D = np.eye(4)
    D[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    D[:3, 3] = p[:3]
    return D


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of ``image (H, W)`` at ``uv (N, 2)`` (pixel centres at integers).

    Returns:
        ``(values (M,), inside (N,) bool)``: values of the points inside the image.
    """
    H, W = image.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)
    u, v = u[inside], v[inside]
    u0, v0 = u.astype(np.int64), v.astype(np.int64)
    fu, fv = (u - u0).astype(np.float32), (v - v0).astype(np.float32)
    flat = image.ravel()
    i = v0 * W + u0
    top = flat[i] * (1 - fu) + flat[i + 1] * fu
    bottom = flat[i + W] * (1 - fu) + flat[i + W + 1] * fu
    return top * (1 - fv) + bottom * fv, inside


class JointObjective:
    """``f(p)``: the information measure of all frames at one pyramid level (lower is better).

    Args:
        views: the prepared frames.
        level: pyramid level (0: full resolution).
        bins: histogram bins per variable.
        smoothing: Gaussian sigma of the histogram, in bins.
        measure: ``"nid"`` (normalised information distance, minimised) or ``"mi"``
            (mutual information, returned negated so that lower is better too).
        point_step: use every ``point_step``-th point (coarse levels need fewer).
        info_weight: weight of the information term.
        edge_weight: weight of the depth-edge term (0: off).
        edge_tau: fall-off of the edge score, pixels at this level.
        gradient_weight: weight of the gradient-orientation term (0: off).
        gradient_blur: Gaussian sigma (pixels at this level) before the image derivatives.
        gradient_range_m: when > 0, a point's weight in the gradient term is
            :func:`range_weight` of its range (near points count less; 0: all count the same).
        keep: per view, ``(N_i,)`` bool, the points every term uses (default: all); see
            :func:`~dxq_lightning.calibration.direct.views.in_view_throughout`.
    """

    def __init__(
        self,
        views: Sequence[FrameView],
        level: int = 0,
        bins: int = 32,
        smoothing: float = 1.0,
        measure: str = "nid",
        point_step: int = 1,
        info_weight: float = 1.0,
        edge_weight: float = 0.0,
        edge_tau: float = 3.0,
        gradient_weight: float = 0.0,
        gradient_blur: float = 1.0,
        gradient_range_m: float = 0.0,
        keep: Sequence[np.ndarray] | None = None,
    ) -> None:
        if measure not in MEASURES:
            raise ValueError(f"measure {measure!r}: must be one of {MEASURES}")
        self.level, self.bins, self.smoothing, self.measure = level, bins, smoothing, measure
        self.info_weight, self.edge_weight, self.gradient_weight = info_weight, edge_weight, gradient_weight
        if keep is not None and len(keep) != len(views):
            raise ValueError(f"keep: {len(keep)} masks for {len(views)} views")
        kept = [np.ones(len(v.points), bool) if keep is None else np.asarray(k, bool)
                for v, k in zip(views, keep or [None] * len(views))]  # fmt: skip
        step = point_step
        self.frames = [
            (v.points[k][::step], v.intensity[k][::step], v.T_start, v.intrinsics(level), v.pyramid[level])
            for v, k in zip(views, kept)
        ]
        self.edges = [
            (v.points[v.edge & k], v.points[~v.edge & k][::BACKGROUND_STEP], v.T_start, v.intrinsics(level),
             edge_score_map(v.pyramid[level], edge_tau))
            for v, k in zip(views, kept)
            if edge_weight > 0
        ]  # fmt: skip
        self.gradients = [
            (v.points[strong], v.gradient[strong] * range_weight(v.points[strong], gradient_range_m)[:, None],
             v.T_start, v.intrinsics(level),
             *image_gradients(v.pyramid[level], gradient_blur))
            for v, k in zip(views, kept)
            if gradient_weight > 0
            for strong in [_strong_gradients(v.gradient) & k]  # the threshold does not depend on ``keep``
        ]  # fmt: skip
        self.evaluations = 0

    def samples(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(intensity (M,), grey (M,))`` of all frames' points in view under ``D(p)``."""
        D = correction_matrix(np.asarray(p, dtype=np.float64))
        a, b = [], []
        for points, intensity, T_start, K, image in self.frames:
            grey, front, inside = _sample(points, T_start @ D, K, image)
            a.append(intensity[front][inside])
            b.append(grey)
        return np.concatenate(a), np.concatenate(b)

    def edge_score(self, p: np.ndarray) -> float:
        """Edge contrast under ``D(p)``: mean edge score of the depth-discontinuity points minus that of
        the other points (in ``[-1, 1]``).

        Subtracting the other points' score removes the pull towards image regions that are full of
        edges anyway (foliage): only the depth edges landing on image edges *more than points in
        general do* counts.
        """
        D = correction_matrix(np.asarray(p, dtype=np.float64))
        edge, background = [], []
        for points, others, T_start, K, score in self.edges:
            edge.append(_sample(points, T_start @ D, K, score)[0])
            background.append(_sample(others, T_start @ D, K, score)[0])
        e, b = (np.concatenate(v) if v else np.zeros(0) for v in (edge, background))
        return (float(e.mean()) if e.size else 0.0) - (float(b.mean()) if b.size else 0.0)

    def gradient_alignment(self, p: np.ndarray) -> float:
        """Magnitude-weighted mean ``|cos|`` between the LiDAR intensity and the image gradients under
        ``D(p)`` (in ``[0, 1]``; about ``2 / pi`` for unrelated orientations)."""
        D = correction_matrix(np.asarray(p, dtype=np.float64))
        dot = mag = 0.0
        for points, g_lidar, T_start, K, gx, gy in self.gradients:
            sx, front, inside = _sample(points, T_start @ D, K, gx)
            sy = _sample(points, T_start @ D, K, gy)[0]
            d, m = orientation_alignment(g_lidar[front][inside], np.column_stack([sx, sy]))
            dot, mag = dot + d, mag + m
        return dot / mag if mag > 0 else 0.0

    def histogram(self, p: np.ndarray) -> np.ndarray:
        """``(bins, bins)`` soft joint histogram (intensity rows, grey columns) under ``D(p)``."""
        a, b = self.samples(p)
        return soft_joint_histogram(a, b, self.bins, smoothing=self.smoothing)

    def information(self, p: np.ndarray) -> float:
        """The information term alone: NID, or minus the MI (lower is better)."""
        hist = self.histogram(p)
        if hist.sum() <= 0:
            return 1.0 if self.measure == "nid" else 0.0
        if self.measure == "nid":
            return normalized_information_distance(hist)
        return -mutual_information(hist)

    def __call__(self, p: np.ndarray) -> float:
        self.evaluations += 1
        value = self.info_weight * self.information(p) if self.info_weight > 0 else 0.0
        if self.edge_weight > 0:
            value += self.edge_weight * (1.0 - self.edge_score(p))
        if self.gradient_weight > 0:
            value += self.gradient_weight * (1.0 - self.gradient_alignment(p))
        return value


def range_weight(points: np.ndarray, range_m: float) -> np.ndarray:
    """``(N,)`` ``min(1, r / range_m)^2`` of ``points (N, 3)`` at range ``r`` (all 1 when ``range_m <= 0``).

    A translation error ``t`` moves a point at depth ``Z`` in the image by about ``t / Z`` radians,
    a rotation error moves every point by the same angle: near points tell the rotation apart
    from an unknown translation least, so they count less. (Scaling a point's LiDAR gradient scales
    both of its sums in the alignment ratio, so this is its weight there.)
    """
    if range_m <= 0:
        return np.ones(len(points))
    return np.minimum(1.0, np.linalg.norm(points, axis=1) / range_m) ** 2


def _strong_gradients(gradient: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: points whose gradient magnitude is above :data:`GRADIENT_QUANTILE` of the non-zero ones."""
    mag = np.linalg.norm(gradient, axis=1)
    nonzero = mag[mag > 0]
    return mag > (np.percentile(nonzero, GRADIENT_QUANTILE) if nonzero.size else np.inf)


def _sample(points: np.ndarray, T: np.ndarray, K: np.ndarray, image: np.ndarray):
    """Project ``points (N, 3)`` through ``T``/``K`` and sample ``image`` bilinearly.

    Returns:
        ``(values (M,), front (N,) bool, inside (F,) bool)``: values of the points beyond
        :data:`~dxq_lightning.calibration.direct.views.NEAR_CUT_M` (``front``) that land inside
        the image (``inside``, among the front ones).
    """
    uv, _, front = project_numpy(points, T, K, NEAR_CUT_M)
    values, inside = sample_bilinear(image, uv[front])
    return values, front, inside
