"""The shared synthetic pose problem of the pose-layer tests (Gauss-Newton, EPnP-RANSAC, the gate).

Points at 5-50 m that project inside a 375 x 1242 KITTI-like image under a KITTI-like
``T_gt`` (the nominal LiDAR -> camera axes, up to 2 degrees off per axis, translation
jittered by up to 5 cm), their exact (or noisy) pixels, and a ``T_init`` perturbed by the
paper's +-10 cm / +-5 degree range.
"""

from __future__ import annotations

import math

import torch

from dxq_lightning.geometry import (
    calibration_error,
    euler_to_matrix,
    inverse_transform,
    make_transform,
    project_points,
    sample_perturbation,
)

F64 = torch.float64
HEIGHT, WIDTH = 375, 1242
K_KITTI = torch.tensor([[721.0, 0.0, 609.0], [0.0, 721.0, 172.0], [0.0, 0.0, 1.0]], dtype=F64)
R_KITTI = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], dtype=F64)


def make_scene(batch: int, n: int, seed: int = 0, noise_px: float = 0.0):
    """One pose problem per frame, drawn from ``seed``.

    Returns:
        ``points (B, N, 3)`` LiDAR points, ``targets (B, N, 2)`` their pixels under ``T_gt``
        (plus Gaussian noise of ``noise_px`` per component), ``K (B, 3, 3)``,
        ``T_gt (B, 4, 4)`` and ``T_init (B, 4, 4)``, all float64.
    """
    g = torch.Generator().manual_seed(seed)
    offsets = (torch.rand(batch, 3, generator=g, dtype=F64) * 2 - 1) * math.radians(2.0)
    R_gt = R_KITTI @ euler_to_matrix(offsets)
    t_gt = (
        torch.tensor([0.06, -0.08, -0.27], dtype=F64)
        + (torch.rand(batch, 3, generator=g, dtype=F64) - 0.5) * 0.1
    )
    T_gt = make_transform(R_gt, t_gt)
    u = torch.rand(batch, n, generator=g, dtype=F64) * (WIDTH - 1)
    v = torch.rand(batch, n, generator=g, dtype=F64) * (HEIGHT - 1)
    z = 5.0 + torch.rand(batch, n, generator=g, dtype=F64) * 45.0
    cam = torch.stack([(u - 609.0) / 721.0 * z, (v - 172.0) / 721.0 * z, z], dim=-1)
    points = (cam - t_gt[:, None]) @ R_gt  # R^T (X - t), row-vector form
    K = K_KITTI.expand(batch, 3, 3).clone()
    targets, _, _ = project_points(points, T_gt, K)
    if noise_px > 0:
        targets = targets + torch.randn(targets.shape, generator=g, dtype=F64) * noise_px
    dT = sample_perturbation(batch, generator=g)
    T_init = T_gt @ inverse_transform(dT)
    return points, targets, K, T_gt, T_init


def all_true(batch: int, n: int) -> torch.Tensor:
    """``(B, N)`` bool mask with every point valid."""
    return torch.ones(batch, n, dtype=torch.bool)


def max_errors(T_pred: torch.Tensor, T_gt: torch.Tensor) -> tuple[float, float]:
    """Worst rotation error (degrees) and translation error (cm) over the batch."""
    err = calibration_error(T_pred, T_gt)
    return err["E_r"].max().item(), err["E_t"].max().item()
