"""EPnP + RANSAC baseline: clean recovery, outlier rejection, fallbacks, batching."""

from __future__ import annotations

import torch
from pose_scenes import F64, make_scene

from dxq_lightning.geometry import calibration_error
from dxq_lightning.model.pnp_ransac import solve_pnp_ransac


def test_recovers_perturbation_on_clean_data():
    points, targets, K, T_gt, T_init = make_scene(3, 200, seed=1)
    T_pred, info = solve_pnp_ransac(points, targets, torch.ones(3, 200, dtype=torch.bool), K, T_init)
    err = calibration_error(T_pred, T_gt)
    assert (err["E_r"] < 1e-3).all() and (err["E_t"] < 1e-2).all()
    assert info["ok"].all() and (info["inliers"] == 200).all()
    assert T_pred.dtype == T_init.dtype and not T_pred.requires_grad


def test_rejects_thirty_percent_outliers():
    points, targets, K, T_gt, T_init = make_scene(2, 300, seed=2)
    g = torch.Generator().manual_seed(3)
    outlier = torch.rand(2, 300, generator=g) < 0.3
    shift = 20.0 + torch.rand(2, 300, 2, generator=g, dtype=F64) * 100.0
    noisy = torch.where(outlier.unsqueeze(-1), targets + shift, targets)
    T_pred, info = solve_pnp_ransac(points, noisy, torch.ones(2, 300, dtype=torch.bool), K, T_init)
    err = calibration_error(T_pred, T_gt)
    assert (err["E_r"] < 1e-3).all() and (err["E_t"] < 1e-2).all()
    torch.testing.assert_close(info["inliers"], (~outlier).sum(1))
    # refine=True (LM on the inliers) keeps it exact too.
    T_ref, _ = solve_pnp_ransac(points, noisy, torch.ones(2, 300, dtype=torch.bool), K, T_init, refine=True)
    assert (calibration_error(T_ref, T_gt)["E_r"] < 1e-4).all()


def test_too_few_points_fall_back_to_init():
    points, targets, K, T_gt, T_init = make_scene(3, 50, seed=4)
    mask = torch.ones(3, 50, dtype=torch.bool)
    mask[0, 3:] = False  # 3 points
    mask[2] = False  # none
    targets[1, 10:] = float("nan")  # non-finite correspondences count as missing: 10 remain
    T_pred, info = solve_pnp_ransac(points, targets, mask, K, T_init)
    assert info["ok"].tolist() == [False, True, False]
    torch.testing.assert_close(T_pred[0], T_init[0], atol=0, rtol=0)
    torch.testing.assert_close(T_pred[2], T_init[2], atol=0, rtol=0)
    assert info["inliers"][0].item() == 0 and info["inliers"][1].item() == 10
    assert calibration_error(T_pred[1:2], T_gt[1:2])["E_r"].item() < 1e-3


def test_batch_equals_per_frame_and_float32_io():
    points, targets, K, _, T_init = make_scene(3, 120, seed=5)
    targets = targets + torch.randn(targets.shape, generator=torch.Generator().manual_seed(6), dtype=F64)
    mask = torch.ones(3, 120, dtype=torch.bool)
    mask[1, 60:] = False
    T_batch, info = solve_pnp_ransac(points, targets, mask, K, T_init)
    for b in range(3):
        s = slice(b, b + 1)
        T_one, info_one = solve_pnp_ransac(points[s], targets[s], mask[s], K[s], T_init[s])
        torch.testing.assert_close(T_batch[s], T_one, atol=1e-9, rtol=0)
        assert info["inliers"][b] == info_one["inliers"][0]
    T32, _ = solve_pnp_ransac(points.float(), targets.float(), mask, K.float(), T_init.float())
    assert T32.dtype == torch.float32
