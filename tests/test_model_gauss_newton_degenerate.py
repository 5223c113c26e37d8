"""Gauss-Newton pose layer on degenerate input: no weight, too few points, coincident points,
points behind the camera, everything masked with NaN garbage. Outputs and gradients stay finite,
and a frame that cannot be solved keeps its ``T_init`` (``diag["ok"]`` says so)."""

from __future__ import annotations

import torch
from pose_scenes import F64, all_true, make_scene, max_errors
from test_model_gauss_newton import EXACT

from dxq_lightning.model.gauss_newton import GaussNewtonPose


def _assert_finite_outputs_and_grads(points, targets, weights, mask, K, T_init, expect_ok):
    targets = targets.clone().requires_grad_()
    weights = weights.clone().requires_grad_()
    T_pred, diag = GaussNewtonPose(**EXACT)(points, targets, weights, mask, K, T_init)
    assert torch.isfinite(T_pred).all()
    assert torch.isfinite(diag["rms_px"]).all() and torch.isfinite(diag["effective_points"]).all()
    assert diag["ok"].tolist() == expect_ok
    T_pred.sum().backward()
    assert torch.isfinite(targets.grad).all() and torch.isfinite(weights.grad).all()
    return T_pred, diag, targets.grad, weights.grad


def test_all_weights_zero_returns_init_with_zero_gradient():
    points, targets, K, _, T_init = make_scene(2, 50, seed=11)
    T_pred, diag, g_t, g_w = _assert_finite_outputs_and_grads(
        points, targets, torch.zeros(2, 50, dtype=F64), all_true(2, 50), K, T_init, [False, False]
    )
    torch.testing.assert_close(T_pred, T_init, atol=0, rtol=0)
    assert (g_t == 0).all() and (g_w == 0).all()
    assert torch.isinf(diag["condition"]).all()
    assert (diag["rms_px"] == 0).all() and (diag["effective_points"] == 0).all()


def test_two_points_fall_back_but_other_frames_solve():
    points, targets, K, T_gt, T_init = make_scene(2, 50, seed=12)
    mask = all_true(2, 50)
    mask[0, 2:] = False
    T_pred, _, _, _ = _assert_finite_outputs_and_grads(
        points, targets, torch.ones(2, 50, dtype=F64), mask, K, T_init, [False, True]
    )
    torch.testing.assert_close(T_pred[0], T_init[0], atol=0, rtol=0)
    assert max_errors(T_pred[1:], T_gt[1:])[0] < 1e-4


def test_coincident_points_stay_finite():
    points, targets, K, _, T_init = make_scene(1, 10, seed=13)
    points = points[:, :1].expand(1, 10, 3).clone()
    targets = targets[:, :1].expand(1, 10, 2).clone() + 3.0
    _, diag, _, _ = _assert_finite_outputs_and_grads(
        points, targets, torch.ones(1, 10, dtype=F64), all_true(1, 10), K, T_init, [True]
    )
    # Rank 2 of 6: the conditioning measure says so.
    assert diag["condition"].item() > 1e8


def test_points_behind_camera_are_ignored():
    points, targets, K, T_gt, T_init = make_scene(1, 60, seed=14)
    # Mirror 20 points through the camera centre (under T_gt): behind the camera, with
    # garbage targets that would wreck the fit if used.
    cam = points @ T_gt[0, :3, :3].T + T_gt[0, :3, 3]
    behind = cam.clone()
    behind[0, :20] = -cam[0, :20]
    points_b = (behind - T_gt[0, :3, 3]) @ T_gt[0, :3, :3]
    targets_b = targets.clone()
    targets_b[0, :20] = 0.0
    T_pred, _, _, _ = _assert_finite_outputs_and_grads(
        points_b, targets_b, torch.ones(1, 60, dtype=F64), all_true(1, 60), K, T_init, [True]
    )
    assert max_errors(T_pred, T_gt)[0] < 1e-4
    # All behind: fallback.
    all_behind = points_b[:, :20].repeat(1, 3, 1)
    _assert_finite_outputs_and_grads(
        all_behind, targets_b, torch.ones(1, 60, dtype=F64), all_true(1, 60), K, T_init, [False]
    )


def test_all_masked_with_nan_garbage_is_nan_free():
    points, targets, K, _, T_init = make_scene(2, 20, seed=15)
    points = torch.full_like(points, float("nan"))
    targets = torch.full_like(targets, float("inf"))
    weights = torch.full((2, 20), float("nan"), dtype=F64)
    T_pred, _, g_t, g_w = _assert_finite_outputs_and_grads(
        points, targets, weights, torch.zeros(2, 20, dtype=torch.bool), K, T_init, [False, False]
    )
    torch.testing.assert_close(T_pred, T_init, atol=0, rtol=0)
    assert (g_t == 0).all() and (g_w == 0).all()

