"""Gauss-Newton pose layer: exact recovery, OpenCV agreement, the analytic step against autograd,
gradcheck, batching and padding, float32 and autocast, truncated backward, Huber, early stopping.

Degenerate input: ``test_model_gauss_newton_degenerate.py``; the pose prior (MAP):
``test_model_gauss_newton_prior.py``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from pose_scenes import F64, all_true, make_scene, max_errors

from dxq_lightning.geometry import calibration_error, project_points, se3_exp
from dxq_lightning.model.gauss_newton import GaussNewtonPose

# The exact-algebra tests compare against float64 references to ~1e-12: float64 Jacobian and
# no early stop (the inference defaults are float32 and a 1e-4 tolerance, tests/test_model_gauss_newton_fast_path.py).
EXACT = {"tolerance": 0.0, "jacobian_dtype": F64}


def test_recovers_perturbation_exactly():
    points, targets, K, T_gt, T_init = make_scene(8, 300, seed=1)
    B, N = points.shape[:2]
    T_pred, diag = GaussNewtonPose(iterations=10, **EXACT)(
        points, targets, torch.ones(B, N, dtype=F64), all_true(B, N), K, T_init
    )
    rot_deg, trans_cm = max_errors(T_pred, T_gt)
    assert rot_deg < 1e-4 and trans_cm < 1e-3
    assert diag["ok"].all()
    assert (diag["rms_px"] < 1e-6).all()
    torch.testing.assert_close(diag["effective_points"], torch.full((B,), float(N), dtype=F64))
    assert torch.isfinite(diag["condition"]).all() and (diag["condition"] >= 1).all()
    # Sanity: the perturbation itself was not small.
    init_rot, init_trans = max_errors(T_init, T_gt)
    assert init_rot > 1.0 and init_trans > 3.0


def test_zero_weight_outliers_are_ignored():
    points, targets, K, T_gt, T_init = make_scene(6, 400, seed=2)
    B, N = points.shape[:2]
    g = torch.Generator().manual_seed(3)
    outlier = torch.rand(B, N, generator=g) < 0.3
    shift = (torch.rand(B, N, 2, generator=g, dtype=F64) * 2 - 1) * 150.0
    targets = torch.where(outlier.unsqueeze(-1), targets + shift, targets)
    weights = (~outlier).to(F64)
    T_pred, diag = GaussNewtonPose()(points, targets, weights, all_true(B, N), K, T_init)
    rot_deg, trans_cm = max_errors(T_pred, T_gt)
    assert rot_deg < 1e-4 and trans_cm < 1e-3
    torch.testing.assert_close(diag["effective_points"], (~outlier).sum(1).to(F64))
    # The same outliers with unit weight do hurt: the test can fail.
    T_bad, _ = GaussNewtonPose()(points, targets, torch.ones(B, N, dtype=F64), all_true(B, N), K, T_init)
    assert max_errors(T_bad, T_gt)[0] > 1e-2


def test_matches_opencv_iterative_with_pixel_noise_on_the_same_inliers():
    points, targets, K, T_gt, T_init = make_scene(4, 500, seed=4, noise_px=1.0)
    B, N = points.shape[:2]
    outlier = torch.rand(B, N, generator=torch.Generator().manual_seed(40)) < 0.3
    targets = torch.where(outlier.unsqueeze(-1), targets + 60.0, targets)
    T_pred, _ = GaussNewtonPose(iterations=10)(points, targets, (~outlier).to(F64), all_true(B, N), K, T_init)
    for b in range(B):
        keep = (~outlier[b]).numpy()
        Ti = T_init[b].numpy()
        rvec, _ = cv2.Rodrigues(Ti[:3, :3])
        tvec = Ti[:3, 3:].copy()
        found, rvec, tvec = cv2.solvePnP(
            points[b].numpy()[keep],
            targets[b].numpy()[keep],
            K[b].numpy(),
            None,
            rvec,
            tvec,
            useExtrinsicGuess=True,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        assert found
        T_cv = np.eye(4)
        T_cv[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_cv[:3, 3] = tvec.ravel()
        err = calibration_error(T_pred[b : b + 1], torch.from_numpy(T_cv)[None])
        assert err["E_r"].item() < 0.01 and err["E_t"].item() < 0.05
    # With noise the pose is no longer exact, so agreement above is not trivial.
    assert max_errors(T_pred, T_gt)[0] > 1e-4


def _reference_gauss_newton_step(points, targets, weights, K, T):
    """One undamped GN step with the Jacobian from autograd (independent of the layer)."""

    def residual(delta):
        # Full pinhole K @ X (Kornia's project_points ignores the skew K[0, 1]).
        Tk = T @ se3_exp(delta)
        uvw = (points @ Tk[:, :3, :3].transpose(1, 2) + Tk[:, None, :3, 3]) @ K.transpose(1, 2)
        return (targets - uvw[..., :2] / uvw[..., 2:]).reshape(points.shape[0], -1)

    delta0 = torch.zeros(points.shape[0], 6, dtype=F64)
    r = residual(delta0)
    J = -torch.autograd.functional.jacobian(residual, delta0)  # (B, 2N, B, 6)
    J = torch.stack([J[b, :, b] for b in range(points.shape[0])])  # (B, 2N, 6)
    w = weights.unsqueeze(-1).expand(-1, -1, 2).reshape(points.shape[0], -1)
    H = J.transpose(1, 2) @ (J * w.unsqueeze(-1))
    g = J.transpose(1, 2) @ (w * r).unsqueeze(-1)
    return T @ se3_exp(torch.linalg.solve(H, g).squeeze(-1))


@pytest.mark.parametrize("skew", [0.0, 3.5])
def test_one_step_equals_autograd_gauss_newton_step(skew):
    """Checks the analytic Jacobian (module docstring) against autograd, skewed K included."""
    points, targets, K, _, T_init = make_scene(3, 40, seed=5, noise_px=0.5)
    K[:, 0, 1] = skew
    K[:, 1, 1] = 700.0
    weights = 0.5 + torch.rand(3, 40, generator=torch.Generator().manual_seed(6), dtype=F64)
    layer = GaussNewtonPose(iterations=1, damping=0.0, damping_abs=1e-12, **EXACT)
    T_one, _ = layer(points, targets, weights, all_true(3, 40), K, T_init)
    torch.testing.assert_close(
        T_one, _reference_gauss_newton_step(points, targets, weights, K, T_init), atol=1e-10, rtol=0
    )


def test_gradcheck_targets_and_weights():
    points, targets, K, _, T_init = make_scene(2, 12, seed=7, noise_px=2.0)
    weights = 0.5 + torch.rand(2, 12, 2, generator=torch.Generator().manual_seed(8), dtype=F64)
    mask = all_true(2, 12)
    layer = GaussNewtonPose(iterations=3)

    def f(tgt, w):
        return layer(points, tgt, w, mask, K, T_init)[0]

    assert torch.autograd.gradcheck(f, (targets.requires_grad_(), weights.requires_grad_()))


def test_gradcheck_points_intrinsics_and_per_point_weights_with_huber():
    points, targets, K, _, T_init = make_scene(2, 10, seed=9, noise_px=2.0)
    weights = 0.5 + torch.rand(2, 10, generator=torch.Generator().manual_seed(10), dtype=F64)
    layer = GaussNewtonPose(iterations=2, huber_delta=1.5)

    def f(p, w, k):
        return layer(p, targets, w, all_true(2, 10), k, T_init)[0]

    inputs = (points.requires_grad_(), weights.requires_grad_(), K.requires_grad_())
    assert torch.autograd.gradcheck(f, inputs, fast_mode=True)


@pytest.mark.parametrize("cpu_chunk_points", [None, 160])
def test_batch_equals_per_frame(cpu_chunk_points):
    """Also with the CPU chunking (160 points = 2 frames per chunk)."""
    points, targets, K, _, T_init = make_scene(5, 80, seed=16, noise_px=1.0)
    weights = 0.2 + torch.rand(5, 80, 2, generator=torch.Generator().manual_seed(17), dtype=F64)
    layer = GaussNewtonPose(iterations=5, cpu_chunk_points=cpu_chunk_points, **EXACT)
    T_batch, diag_batch = layer(points, targets, weights, all_true(5, 80), K, T_init)
    for b in range(5):
        s = slice(b, b + 1)
        T_one, diag_one = layer(points[s], targets[s], weights[s], all_true(1, 80), K[s], T_init[s])
        torch.testing.assert_close(T_batch[s], T_one, atol=1e-12, rtol=0)
        for key in ("rms_px", "effective_points", "condition"):
            torch.testing.assert_close(diag_batch[key][s], diag_one[key], atol=1e-9, rtol=1e-9)


def test_padding_with_garbage_does_not_change_the_result():
    points, targets, K, _, T_init = make_scene(2, 60, seed=18, noise_px=1.0)
    layer = GaussNewtonPose(iterations=5, **EXACT)
    weights = torch.ones(2, 60, dtype=F64)
    T_ref, diag_ref = layer(points, targets, weights, all_true(2, 60), K, T_init)
    pad = 25
    garbage_p = torch.cat(
        [torch.full((2, 5, 3), float("nan")), torch.full((2, 10, 3), 1e30), -torch.ones(2, 10, 3)], 1
    )
    garbage_t = torch.cat([torch.full((2, 5, 2), float("inf")), torch.randn(2, 20, 2) * 1e6], 1)
    garbage_w = torch.cat([torch.full((2, 5), float("nan")), torch.full((2, 20), 1e9)], 1)
    mask = torch.cat([all_true(2, 60), torch.zeros(2, pad, dtype=torch.bool)], 1)
    T_pad, diag_pad = layer(
        torch.cat([points, garbage_p.to(F64)], 1),
        torch.cat([targets, garbage_t.to(F64)], 1),
        torch.cat([weights, garbage_w.to(F64)], 1),
        mask,
        K,
        T_init,
    )
    torch.testing.assert_close(T_pad, T_ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(diag_pad["rms_px"], diag_ref["rms_px"], atol=1e-9, rtol=0)


def test_weight_scale_does_not_matter_much_and_diagnostics_match_hand_values():
    points, targets, K, _, T_init = make_scene(2, 100, seed=19, noise_px=1.5)
    weights = 0.1 + torch.rand(2, 100, generator=torch.Generator().manual_seed(20), dtype=F64)
    layer = GaussNewtonPose(**EXACT)
    T_pred, diag = layer(points, targets, weights, all_true(2, 100), K, T_init)
    T_scaled, _ = layer(points, targets, weights * 1000.0, all_true(2, 100), K, T_init)
    torch.testing.assert_close(T_scaled, T_pred, atol=1e-9, rtol=0)
    uv, _, _ = project_points(points, T_pred, K)
    sq = ((targets - uv) ** 2).sum(-1)
    rms = torch.sqrt((weights * sq).sum(1) / weights.sum(1))
    torch.testing.assert_close(diag["rms_px"], rms, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(diag["effective_points"], weights.sum(1) ** 2 / (weights**2).sum(1))
    # Noise of 1.5 px per component: rms of the 2-vector is about 1.5 * sqrt(2).
    assert ((diag["rms_px"] > 1.5) & (diag["rms_px"] < 2.7)).all()


def test_float32_inputs_autocast_and_float32_jacobian():
    points, targets, K, T_gt, T_init = make_scene(3, 200, seed=21)
    w = torch.ones(3, 200)
    args = (points.float(), targets.float(), w, all_true(3, 200), K.float(), T_init.float())
    T32, _ = GaussNewtonPose()(*args)
    assert T32.dtype == torch.float32
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        T_auto, _ = GaussNewtonPose()(*args)
    torch.testing.assert_close(T_auto, T32, atol=0, rtol=0)
    assert max_errors(T32.double(), T_gt)[0] < 1e-3
    # float32 Jacobian, float64 residuals: the same fixed point.
    args64 = (points, targets, w.double(), all_true(3, 200), K, T_init)
    targets64 = (targets + 0.7).requires_grad_()  # off the exact solution: a real gradient
    args64 = (points, targets64) + args64[2:]
    T_fast, _ = GaussNewtonPose(jacobian_dtype=torch.float32)(*args64)
    T_ref, _ = GaussNewtonPose()(*args64)
    rot_deg, trans_cm = max_errors(T_fast, T_ref)
    assert rot_deg < 1e-5 and trans_cm < 1e-4
    (g_fast,) = torch.autograd.grad(T_fast[:, :3, 3].sum(), targets64)
    (g_ref,) = torch.autograd.grad(T_ref[:, :3, 3].sum(), targets64)
    assert (g_fast - g_ref).norm() < 1e-4 * g_ref.norm()


def test_truncated_backward_keeps_the_result_and_a_gradient():
    points, targets, K, _, T_init = make_scene(2, 50, seed=22, noise_px=1.0)
    targets = targets.requires_grad_()
    T_full, _ = GaussNewtonPose(iterations=6)(
        points, targets, torch.ones(2, 50, dtype=F64), all_true(2, 50), K, T_init
    )
    T_trunc, _ = GaussNewtonPose(iterations=6, grad_iterations=1)(
        points, targets, torch.ones(2, 50, dtype=F64), all_true(2, 50), K, T_init
    )
    torch.testing.assert_close(T_trunc, T_full, atol=1e-12, rtol=0)
    (g_full,) = torch.autograd.grad(T_full[:, :3, 3].sum(), targets)
    (g_trunc,) = torch.autograd.grad(T_trunc[:, :3, 3].sum(), targets)
    # Near convergence the last step carries most of the sensitivity (the rest comes from
    # how J changes with the pose, a residual-sized term with 1 px noise).
    assert (g_trunc - g_full).norm() < 0.05 * g_full.norm()
    assert g_full.norm() > 0


def test_huber_reduces_the_pull_of_unflagged_outliers():
    points, targets, K, T_gt, T_init = make_scene(2, 300, seed=23, noise_px=0.5)
    g = torch.Generator().manual_seed(24)
    outlier = torch.rand(2, 300, generator=g) < 0.1
    targets = torch.where(outlier.unsqueeze(-1), targets + 40.0, targets)
    w = torch.ones(2, 300, dtype=F64)
    plain, _ = GaussNewtonPose()(points, targets, w, all_true(2, 300), K, T_init)
    robust, _ = GaussNewtonPose(iterations=20, huber_delta=2.0)(
        points, targets, w, all_true(2, 300), K, T_init
    )
    assert max_errors(robust, T_gt)[0] < 0.3 * max_errors(plain, T_gt)[0]


def test_inference_stops_on_convergence_with_the_same_result(monkeypatch):
    points, targets, K, T_gt, T_init = make_scene(4, 300, seed=43, noise_px=0.5)
    B, N = points.shape[:2]
    weights, mask = torch.ones(B, N, dtype=F64), all_true(B, N)
    calls = []
    original = GaussNewtonPose._normal_equations

    def counting(self, problem, T):
        calls.append(1)
        return original(self, problem, T)

    monkeypatch.setattr(GaussNewtonPose, "_normal_equations", counting)
    with torch.no_grad():
        T_all, _ = GaussNewtonPose(iterations=10, tolerance=0.0, jacobian_dtype=F64)(points, targets, weights, mask, K, T_init)
        full = len(calls)
        calls.clear()
        T_stop, diag = GaussNewtonPose(iterations=10, tolerance=1e-7, jacobian_dtype=F64)(points, targets, weights, mask, K, T_init)
    assert full == 10 and len(calls) < 10
    torch.testing.assert_close(T_stop, T_all, atol=1e-9, rtol=0)
    assert diag["ok"].all()
    # With autograd every step is unrolled: the same fixed count as before.
    calls.clear()
    GaussNewtonPose(iterations=10)(points, targets.clone().requires_grad_(), weights, mask, K, T_init)
    assert len(calls) == 10
    with pytest.raises(ValueError, match="tolerance"):
        GaussNewtonPose(tolerance=-1.0)
