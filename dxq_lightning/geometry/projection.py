"""Pinhole projection of LiDAR points through an extrinsic.

One model, ``uv = K X / Z`` with points at ``Z <= MIN_DEPTH`` invalid (their ``uv`` finite), in the
two layouts its callers need: :func:`project_points` per point ``(B, N, 2)`` (Kornia, differentiable,
what losses and metrics use) and :func:`project_rows` on contiguous ``(B, 2, N)`` rows (what the
renderer uses: ``K [R | t]`` as one matrix product, faster on whole scans). The two orders of the
same arithmetic agree to rounding. :mod:`~dxq_lightning.geometry.numpy_projection` is the NumPy
mirror for the CPU-only callers.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import denormalize_points_with_intrinsics

from dxq_lightning.geometry._checks import check_shape

MIN_DEPTH = 0.1
"""Points closer than this (metres, along the optical axis) count as not in front of the camera."""


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply rigid transforms to point sets.

    Args:
        T: ``(B, 4, 4)``.
        points: ``(B, N, 3)``.

    Returns:
        ``(B, N, 3)`` equal to ``R @ p + t`` for every point.
    """
    check_shape("T", T, "B", 4, 4)
    check_shape("points", points, "B", "N", 3)
    return points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


def project_points(
    points: torch.Tensor,
    T_cam_lidar: torch.Tensor,
    K: torch.Tensor,
    min_depth: float = MIN_DEPTH,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project LiDAR points into the image (the paper's eqs. 1-2).

    Args:
        points: LiDAR-frame points ``(B, N, 3)``.
        T_cam_lidar: extrinsics ``(B, 4, 4)`` mapping LiDAR points into the camera frame.
        K: intrinsics ``(B, 3, 3)``.
        min_depth: points with camera ``z <= min_depth`` are marked invalid.

    Returns:
        - ``uv`` ``(B, N, 2)``: pixel coordinates, pixel centres at integers. For invalid
          points ``uv`` is finite but meaningless (their depth is clamped before the divide).
        - ``inv_depth`` ``(B, N)``: ``1 / z`` for valid points, 0 for invalid ones.
        - ``valid`` ``(B, N)`` bool: in front of the camera (``z > min_depth``). Whether the
          pixel lies inside the image is decided by the rasteriser.
    """
    check_shape("points", points, "B", "N", 3)
    check_shape("K", K, points.shape[0], 3, 3)
    p_cam = transform_points(T_cam_lidar, points)
    z = p_cam[..., 2]
    valid = z > min_depth
    # Clamp before the divide so that points behind the camera give finite values and finite
    # gradients; they are masked out by `valid` anyway. This is kornia's `project_points`
    # (divide, then apply K) with the clamp in between, which kornia does not do (kornia#4555).
    z_safe = torch.where(valid, z, torch.full_like(z, min_depth))
    xy = p_cam[..., :2] / z_safe.unsqueeze(-1)
    uv = denormalize_points_with_intrinsics(xy, K[:, None])
    # kornia applies fx, fy, cx, cy only; a skewed K (s = K[0, 1]) adds s * y to u, as in the
    # Gauss-Newton layer's Jacobian.
    skew = K[:, 0, 1, None] * xy[..., 1]
    uv = torch.stack([uv[..., 0] + skew, uv[..., 1]], dim=-1)
    inv_depth = torch.where(valid, 1.0 / z_safe, torch.zeros_like(z_safe))
    return uv, inv_depth, valid


def project_rows(
    points: torch.Tensor, K: torch.Tensor, T: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`project_points` as rows: ``K [R | t]`` as one ``(B, 3, 4)`` matrix times the points.

    Every per-point operation after the product runs on contiguous rows (on strided ``(B, N, 2)``
    views they take ~1.5x longer); ``u`` and ``v`` land in one buffer, so no stacking copy follows.

    Args:
        points: ``(B, N, 3)``.
        K: ``(B, 3, 3)`` intrinsics.
        T: ``(B, 4, 4)`` extrinsics.

    Returns:
        ``uv (B, 2, N)``, ``inv_depth (B, N)`` (0 where invalid) and ``valid (B, N)`` bool
        (``z > MIN_DEPTH``), as :func:`project_points`.
    """
    P = K @ T[:, :3]  # (B, 3, 4)
    xyz = torch.baddbmm(P[:, :, 3:], P[:, :, :3], points.transpose(1, 2))  # (B, 3, N)
    return _divide_rows(xyz)


def project_subset_rows(
    points: torch.Tensor, K: torch.Tensor, T: torch.Tensor, batch: torch.Tensor, index: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`project_rows` of a subset of the points: one product per sample on its own points.

    Args:
        points: ``(B, N, 3)``; K: ``(B, 3, 3)``; T: ``(B, 4, 4)``.
        batch: ``(M,)`` long, the sample of each chosen point, sorted.
        index: ``(M,)`` long, flat indices ``b * N + n`` of the chosen points, sorted by ``batch``.

    Returns:
        ``uv (2, M)``, ``inv_depth (M,)`` and ``valid (M,)``.
    """
    B, N = points.shape[:2]
    P = K @ T[:, :3]  # (B, 3, 4)
    chosen = points.reshape(B * N, 3).index_select(0, index)  # (M, 3)
    if B == 1:
        xyz = torch.addmm(P[0, :, 3:], P[0, :, :3], chosen.T)
    else:
        counts = torch.bincount(batch, minlength=B).tolist()
        parts = chosen.split(counts)
        xyz = torch.cat([torch.addmm(P[b, :, 3:], P[b, :, :3], part.T) for b, part in enumerate(parts)], dim=1)
    return _divide_rows(xyz)


def _divide_rows(xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(x, y, z)`` rows ``(..., 3, M)`` -> ``uv (..., 2, M)``, ``inv_depth (..., M)``, ``valid (..., M)``."""
    z = xyz[..., 2, :]
    valid = z > MIN_DEPTH
    inv = 1.0 / torch.where(valid, z, MIN_DEPTH)  # finite behind the camera
    uv = torch.mul(xyz[..., :2, :], inv.unsqueeze(-2))
    return uv, torch.where(valid, inv, 0.0), valid
