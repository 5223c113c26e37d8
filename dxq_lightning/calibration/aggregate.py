"""One extrinsic from many per-frame estimates: a robust, quality-weighted mean on SE(3).

Every frame of a drive gives its own estimate ``T_i`` of the same rigid extrinsic. They
differ by the network's errors, and a few frames (a blank wall, a moving truck, a frame
the model has never seen the like of) are simply wrong. :func:`robust_se3_mean` averages
in the tangent space around the current mean,

    mean <- mean @ exp( sum_i w_i log(mean^-1 T_i) / sum_i w_i ),

over the frames that agree with it, and rejects those that disagree beyond a robust
(median + k * MAD) threshold on their distance from the mean.

**Comparable units.** A frame's distance from the mean combines the translation and the
rotation of ``D_i = mean^-1 T_i`` as metres of displacement::

    d_i = sqrt( |t(D_i)|^2 + (lever_arm * angle(D_i))^2 )

i.e. the rotation counts as the displacement it causes at ``lever_arm`` metres (default
10 m, a typical LiDAR range in a street scene: 0.1 degree there is 1.75 cm). A frame that
is 2 cm off in translation and a frame that is 0.11 degree off in rotation are equally far.

Pure torch in float64, built on :func:`~dxq_lightning.geometry.se3_log` /
:func:`~dxq_lightning.geometry.se3_exp`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dxq_lightning.geometry import geodesic_angle, inverse_transform, se3_exp, se3_log

MAD_TO_SIGMA = 1.4826
"""MAD of a normal distribution times this is its standard deviation."""


@dataclass
class RobustMean:
    """Result of :func:`robust_se3_mean` for ``M`` frames.

    Attributes:
        mean: ``(4, 4)`` float64, the aggregated extrinsic.
        inliers: ``(M,)`` bool, frames that took part in the final mean.
        residuals: ``(M,)`` float64, distance ``d_i`` of each frame from ``mean`` in metres
            (rotation counted at ``lever_arm``; see the module docstring).
        translation_residuals: ``(M,)`` ``|t(mean^-1 T_i)|`` in metres.
        rotation_residuals: ``(M,)`` rotation angle of ``mean^-1 T_i`` in radians.
        tangent: ``(M, 6)`` ``log(mean^-1 T_i)`` as ``[rho, omega]``.
        weights: ``(M,)`` the weights used (0 for rejected frames and frames given weight 0).
        threshold: the final rejection threshold on ``residuals`` in metres.
        iterations: number of mean updates taken.
        converged: whether the update fell below ``tol`` with a stable inlier set.
    """

    mean: torch.Tensor
    inliers: torch.Tensor
    residuals: torch.Tensor
    translation_residuals: torch.Tensor
    rotation_residuals: torch.Tensor
    tangent: torch.Tensor
    weights: torch.Tensor
    threshold: float
    iterations: int
    converged: bool


def nearest_rigid(T: torch.Tensor) -> torch.Tensor:
    """Project the rotation blocks of ``T`` ``(M, 4, 4)`` onto SO(3) (SVD), keep the translations.

    Calibration files with 7 significant digits and float32 estimates are rotations only
    to ~1e-7; the log map and the output should see exact ones.
    """
    U, _, Vh = torch.linalg.svd(T[:, :3, :3])
    D = torch.ones_like(T[:, :3, 3])
    D[:, 2] = torch.sign(torch.linalg.det(U @ Vh))
    out = T.clone()
    out[:, :3, :3] = U @ torch.diag_embed(D) @ Vh
    out[:, 3] = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    return out


def frame_distances(
    mean: torch.Tensor, transforms: torch.Tensor, lever_arm: float = 10.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Distance of each transform from ``mean`` in metres (rotation counted at ``lever_arm``).

    Args:
        mean: ``(4, 4)``.
        transforms: ``(M, 4, 4)``.
        lever_arm: metres at which a rotation's displacement is measured.

    Returns:
        ``d (M,)``, translation ``|t| (M,)`` in metres and rotation angle ``(M,)`` in radians
        of ``mean^-1 T_i``.
    """
    relative = inverse_transform(mean.expand_as(transforms)) @ transforms
    translation = relative[:, :3, 3].norm(dim=-1)
    angle = geodesic_angle(relative[:, :3, :3])
    return torch.sqrt(translation**2 + (lever_arm * angle) ** 2), translation, angle


def robust_threshold(residuals: torch.Tensor, k: float, min_threshold: float) -> float:
    """``max(median + k * 1.4826 * MAD, min_threshold)`` of ``residuals`` ``(M,)``.

    Since every residual at or below the median passes, at least half the frames are kept.
    """
    median = residuals.median()
    mad = (residuals - median).abs().median()
    return max(float(median + k * MAD_TO_SIGMA * mad), float(min_threshold))


def _medoid(transforms: torch.Tensor, lever_arm: float) -> torch.Tensor:
    """The input frame with the smallest sum of distances to all others: a robust start.

    Unweighted on purpose: every frame gets one vote, so a confident outlier cannot pick
    the start (and then, with its weight, hold the mean near itself).
    """
    best_cost, best = math.inf, 0
    for j in range(transforms.shape[0]):
        d, _, _ = frame_distances(transforms[j], transforms, lever_arm)
        cost = float(d.sum())
        if cost < best_cost:
            best_cost, best = cost, j
    return transforms[best].clone()


def robust_se3_mean(
    transforms: torch.Tensor,
    weights: torch.Tensor | None = None,
    k: float = 3.0,
    lever_arm: float = 10.0,
    min_threshold: float = 1e-3,
    max_iterations: int = 100,
    tol: float = 1e-12,
) -> RobustMean:
    """Quality-weighted robust mean of rigid transforms.

    1. Start at the medoid of the frames with positive weight (the frame with the smallest
       sum of distances :func:`frame_distances` to the others, every frame one vote), so
       outliers, however confident, cannot drag the start.
    2. Repeat: distances ``d_i`` of all frames from the mean; threshold
       ``tau = max(median(d) + k * 1.4826 * MAD(d), min_threshold)`` over the frames with
       positive weight; inliers ``d_i <= tau``; tangent step
       ``delta = sum_inliers w_i log(mean^-1 T_i) / sum_inliers w_i``; ``mean <- mean exp(delta)``;
       until ``|delta| < tol`` with an unchanged inlier set, or ``max_iterations``.

    Rotation blocks are first projected onto SO(3) (:func:`nearest_rigid`). The fixed point satisfies ``sum_inliers w_i log(mean^-1 T_i) = 0`` (the weighted Karcher
    mean of the inliers, with the left-invariant log). For identical inputs the result is
    that input; for pure translations it is their weighted average; for rotations about one
    axis it is the rotation by the weighted mean angle.

    Args:
        transforms: ``(M, 4, 4)`` rigid transforms (any float dtype; computed in float64).
        weights: ``(M,)`` non-negative weights (default: all 1). Frames with weight 0 never
            take part and do not set the threshold, but still get residuals.
        k: rejection threshold in robust standard deviations (MAD * 1.4826) above the median.
        lever_arm: metres at which a rotation counts as a displacement (module docstring).
        min_threshold: frames within this many metres of the mean are never rejected
            (guards against MAD = 0 when most frames agree exactly).
        max_iterations: cap on the mean updates.
        tol: convergence threshold on ``|delta|`` (tangent norm).

    Returns:
        :class:`RobustMean`.

    Raises:
        ValueError: wrong shapes, negative or non-finite weights, or no frame with weight > 0.
    """
    if transforms.dim() != 3 or transforms.shape[1:] != (4, 4):
        raise ValueError(f"transforms must have shape (M, 4, 4), got {tuple(transforms.shape)}")
    T = nearest_rigid(transforms.detach().to(torch.float64))
    M = T.shape[0]
    if weights is None:
        w = torch.ones(M, dtype=torch.float64)
    else:
        w = weights.detach().to(torch.float64).reshape(-1)
        if w.shape[0] != M:
            raise ValueError(f"weights must have shape ({M},), got {tuple(weights.shape)}")
        if not torch.isfinite(w).all() or (w < 0).any():
            raise ValueError("weights must be finite and >= 0")
    usable = w > 0
    if not usable.any():
        raise ValueError("no frame has a positive weight: nothing to average")
    if k <= 0 or lever_arm <= 0 or min_threshold < 0:
        raise ValueError(
            f"need k > 0, lever_arm > 0, min_threshold >= 0; got {k}, {lever_arm}, {min_threshold}"
        )

    mean = _medoid(T[usable], lever_arm)
    inliers = usable.clone()
    converged = False
    iterations = 0
    threshold = float(min_threshold)
    for iterations in range(1, max_iterations + 1):
        d, _, _ = frame_distances(mean, T, lever_arm)
        threshold = robust_threshold(d[usable], k, min_threshold)
        new_inliers = usable & (d <= threshold)
        tangent = se3_log(inverse_transform(mean.expand_as(T)) @ T)
        w_in = w * new_inliers
        delta = (w_in[:, None] * tangent).sum(0) / w_in.sum()
        mean = mean @ se3_exp(delta[None])[0]
        stable = bool((new_inliers == inliers).all())
        inliers = new_inliers
        if float(delta.norm()) < tol and stable:
            converged = True
            break

    mean = nearest_rigid(mean[None])[0]  # exp/log round-off accumulates over the iterations
    d, translation, angle = frame_distances(mean, T, lever_arm)
    tangent = se3_log(inverse_transform(mean.expand_as(T)) @ T)
    return RobustMean(
        mean=mean,
        inliers=inliers,
        residuals=d,
        translation_residuals=translation,
        rotation_residuals=angle,
        tangent=tangent,
        weights=w * inliers,
        threshold=threshold,
        iterations=iterations,
        converged=converged,
    )


def quality_weights(
    mean_sigma_px: torch.Tensor, rms_px: torch.Tensor, kept_points: torch.Tensor, ok: torch.Tensor
) -> torch.Tensor:
    """Per-frame weight from the model's own quality numbers: ``n / (sigma^2 + rms^2)``.

    A pose fitted to ``n`` points whose pixel errors have scale ``s`` has a variance of
    order ``s^2 / n``; the weight is its inverse. ``s^2`` adds the network's predicted
    uncertainty of the kept points (``sigma``, what the model *expects* its flow error to
    be) and the weighted reprojection RMS after the pose layer (how well the flows actually
    agree with one rigid motion). Frames the pose layer flagged (``ok`` False), or with a
    non-finite number, get 0.

    Args:
        mean_sigma_px: ``(M,)`` mean uncertainty of the kept points, pixels.
        rms_px: ``(M,)`` weighted reprojection RMS, pixels.
        kept_points: ``(M,)`` number of points kept by the uncertainty gate.
        ok: ``(M,)`` bool, the pose layer's success flag.

    Returns:
        ``(M,)`` float64 weights ``>= 0``.
    """
    s2 = mean_sigma_px.double() ** 2 + rms_px.double() ** 2
    w = kept_points.double() / s2.clamp(min=1e-12)
    good = ok.bool() & torch.isfinite(w) & (kept_points > 0)
    return torch.where(good, w, torch.zeros_like(w))


__all__ = [
    "RobustMean",
    "frame_distances",
    "nearest_rigid",
    "quality_weights",
    "robust_se3_mean",
    "robust_threshold",
]
