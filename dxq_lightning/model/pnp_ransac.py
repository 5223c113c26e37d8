"""EPnP + RANSAC pose from flow correspondences: the paper's ablation "base" (CFNet-style).

The baseline network is trained with the flow loss only; at test time its corrected pixels
``p_hat = p~ + F`` and the LiDAR points go through OpenCV's ``solvePnPRansac`` with EPnP
(minimal sets and the final fit on the inliers). This is *not* differentiable: it runs in
numpy float64 on the CPU, frame by frame, and returns detached tensors.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
import torch

from dxq_lightning.geometry._checks import check_shape

__all__ = ["solve_pnp_ransac"]

logger = logging.getLogger(__name__)

MIN_PNP_POINTS = 6
"""Fewer correspondences than this return ``T_init`` (EPnP needs 4; 6 leaves RANSAC a choice)."""


def solve_pnp_ransac(
    points: torch.Tensor,
    targets: torch.Tensor,
    point_mask: torch.Tensor,
    K: torch.Tensor,
    T_init: torch.Tensor,
    reprojection_error: float = 3.0,
    iterations: int = 1000,
    confidence: float = 0.99,
    refine: bool = False,
    min_points: int = MIN_PNP_POINTS,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Per-frame ``cv2.solvePnPRansac(flags=cv2.SOLVEPNP_EPNP)`` on the masked correspondences.

    EPnP does not use an initial guess, so ``T_init`` only serves as the fallback. Frames with
    fewer than ``min_points`` valid correspondences, where OpenCV fails or raises, or where
    the result is not finite, return ``T_init`` with ``ok=False``.

    Args:
        points: LiDAR-frame points ``(B, N, 3)``.
        targets: pixels ``(B, N, 2)`` (e.g. ``p~ + F``).
        point_mask: ``(B, N)`` bool, valid correspondences.
        K: intrinsics ``(B, 3, 3)`` (no distortion).
        T_init: fallback extrinsics ``(B, 4, 4)``.
        reprojection_error: RANSAC inlier threshold in pixels.
        iterations: maximum RANSAC iterations.
        confidence: RANSAC confidence.
        refine: if True, polish the RANSAC pose with ``cv2.solvePnPRefineLM`` on its inliers
            (not part of the paper's baseline).
        min_points: minimum number of valid correspondences (at least 4).

    Returns:
        - ``T_pred`` ``(B, 4, 4)``, detached, on ``T_init``'s device and dtype.
        - info: ``inliers`` ``(B,)`` long (RANSAC inlier count, 0 on failure) and
          ``ok`` ``(B,)`` bool.
    """
    check_shape("points", points, "B", "N", 3)
    B, N = points.shape[:2]
    check_shape("targets", targets, B, N, 2)
    check_shape("point_mask", point_mask, B, N)
    check_shape("K", K, B, 3, 3)
    check_shape("T_init", T_init, B, 4, 4)
    if min_points < 4:
        raise ValueError(f"min_points must be >= 4 for EPnP, got {min_points}")

    points_np = points.detach().cpu().to(torch.float64).numpy()
    targets_np = targets.detach().cpu().to(torch.float64).numpy()
    mask_np = point_mask.detach().cpu().bool().numpy()
    mask_np &= np.isfinite(points_np).all(-1) & np.isfinite(targets_np).all(-1)
    K_np = K.detach().cpu().to(torch.float64).numpy()
    T_out = T_init.detach().cpu().to(torch.float64).numpy().copy()
    inliers = np.zeros(B, dtype=np.int64)
    ok = np.zeros(B, dtype=bool)

    for b in range(B):
        obj = np.ascontiguousarray(points_np[b][mask_np[b]])
        img = np.ascontiguousarray(targets_np[b][mask_np[b]])
        if len(obj) < min_points:
            continue
        try:
            found, rvec, tvec, inlier_idx = cv2.solvePnPRansac(
                obj,
                img,
                K_np[b],
                None,
                iterationsCount=iterations,
                reprojectionError=reprojection_error,
                confidence=confidence,
                flags=cv2.SOLVEPNP_EPNP,
            )
            if found and inlier_idx is not None and refine and len(inlier_idx) >= 4:
                idx = inlier_idx.ravel()
                rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], K_np[b], None, rvec, tvec)
        except cv2.error as error:
            logger.debug("solvePnPRansac failed on frame %d: %s", b, error)
            continue
        if not found or inlier_idx is None or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
            continue
        R, _ = cv2.Rodrigues(rvec)
        T_out[b, :3, :3] = R
        T_out[b, :3, 3] = tvec.ravel()
        inliers[b] = len(inlier_idx)
        ok[b] = True

    T_pred = torch.from_numpy(T_out).to(device=T_init.device, dtype=T_init.dtype)
    info = {
        "inliers": torch.from_numpy(inliers).to(T_init.device),
        "ok": torch.from_numpy(ok).to(T_init.device),
    }
    return T_pred, info
