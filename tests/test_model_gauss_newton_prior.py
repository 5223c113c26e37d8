"""Gauss-Newton pose layer with the pose prior (MAP): strength 0 is the plain solver, the solution
is a stationary point of the MAP objective, an unobservable translation stays near ``T_init``, the
arguments are checked, and with Huber the prior is relative to the weight after the kernel."""

from __future__ import annotations

import pytest
import torch
from pose_scenes import F64, all_true, make_scene

from dxq_lightning.geometry import calibration_error, inverse_transform, project_points, se3_exp, se3_log
from dxq_lightning.model.gauss_newton import GaussNewtonPose


def test_prior_strength_zero_is_the_plain_solver_and_huge_prior_returns_init():
    points, targets, K, _T_gt, T_init = make_scene(3, 300, seed=11, noise_px=1.0)
    mask = all_true(3, 300)
    weights = torch.ones(3, 300, dtype=F64)
    plain, _ = GaussNewtonPose()(points, targets, weights, mask, K, T_init)
    zero, _ = GaussNewtonPose(prior_strength=0.0)(points, targets, weights, mask, K, T_init)
    assert torch.equal(plain, zero)
    huge, _ = GaussNewtonPose(prior_strength=1e12)(points, targets, weights, mask, K, T_init)
    assert torch.allclose(huge, T_init, atol=1e-8)


def _data_gradient_fd(points, targets, weights, K, T, eps=1e-6):
    """Central finite differences of 1/2 sum w |p_hat - pi(T exp(delta) P)|^2 at delta = 0 (B, 6)."""

    def cost(delta):
        uv, _, _ = project_points(points, T @ se3_exp(delta), K)
        return 0.5 * (weights.unsqueeze(-1) * (targets - uv) ** 2).sum(dim=(1, 2))

    B = points.shape[0]
    grad = torch.zeros(B, 6, dtype=F64)
    for k in range(6):
        step = torch.zeros(B, 6, dtype=F64)
        step[:, k] = eps
        grad[:, k] = (cost(step) - cost(-step)) / (2 * eps)
    return grad


@pytest.mark.parametrize("strength", [0.3, 3.0])
def test_prior_solution_is_a_stationary_point_of_the_map_objective(strength):
    # Independent check by finite differences: at convergence, the gradient of the data term
    # w.r.t. a right increment balances the prior's pull, grad_data + Lambda log(T_init^-1 T) = 0.
    points, targets, K, _T_gt, T_init = make_scene(2, 200, seed=12, noise_px=2.0)
    weights = torch.rand(2, 200, dtype=F64, generator=torch.Generator().manual_seed(3)) + 0.5
    sigmas = (0.05, 0.04)
    # tolerance 0: run all 30 steps (with the prior the iteration converges only linearly, and
    # this test is about the fixed point, not the stopping rule)
    layer = GaussNewtonPose(
        iterations=30, damping=0.0, prior_strength=strength, prior_sigmas=sigmas, tolerance=0.0, jacobian_dtype=F64
    )
    T_pred, _ = layer(points, targets, weights, all_true(2, 200), K, T_init)
    precision = torch.tensor([sigmas[0] ** -2] * 3 + [sigmas[1] ** -2] * 3, dtype=F64)
    Lambda = strength * weights.sum(dim=1, keepdim=True) * precision
    from dxq_lightning.geometry import se3_log

    xi = se3_log(inverse_transform(T_init) @ T_pred)
    grad = _data_gradient_fd(points, targets, weights, K, T_pred)
    pull = Lambda * xi
    assert pull.abs().max() > 1e2  # the prior really moves the answer
    assert torch.allclose(grad + pull, torch.zeros_like(grad), atol=1e-6 * pull.abs().max().item())
    # and it lies between T_init and the unregularised solution
    free, _ = GaussNewtonPose(iterations=30)(points, targets, weights, all_true(2, 200), K, T_init)
    e_free = calibration_error(free, T_init)["E_t"]
    e_map = calibration_error(T_pred, T_init)["E_t"]
    assert (e_map < e_free).all()


def test_prior_keeps_an_unobservable_translation_near_init():
    # Far points (80-100 m) with 3 px noise: translation is barely observable, the plain solver
    # turns the noise into a translation error larger than the initial one; the prior does not.
    g = torch.Generator().manual_seed(5)
    points, targets, K, T_gt, T_init = make_scene(8, 400, seed=13)
    cam = (points @ T_gt[:, :3, :3].transpose(1, 2)) + T_gt[:, None, :3, 3]
    scale = (80.0 + 20.0 * torch.rand(8, 400, 1, generator=g, dtype=F64)) / cam[..., 2:]
    far = ((cam * scale) - T_gt[:, None, :3, 3]) @ T_gt[:, :3, :3]
    targets, _, _ = project_points(far, T_gt, K)
    targets = targets + 3.0 * torch.randn(targets.shape, generator=g, dtype=F64)
    mask, weights = all_true(8, 400), torch.ones(8, 400, dtype=F64)
    plain, _ = GaussNewtonPose()(far, targets, weights, mask, K, T_init)
    with_prior, _ = GaussNewtonPose(prior_strength=1.0)(far, targets, weights, mask, K, T_init)
    e_init = calibration_error(T_init, T_gt)
    e_plain = calibration_error(plain, T_gt)
    e_prior = calibration_error(with_prior, T_gt)
    assert e_plain["E_t"].mean() > 1.5 * e_init["E_t"].mean()
    assert e_prior["E_t"].mean() < 1.2 * e_init["E_t"].mean()
    assert e_prior["E_r"].mean() < 0.2 * e_init["E_r"].mean()  # rotation is still recovered


def test_prior_arguments_are_checked():
    with pytest.raises(ValueError, match="prior_strength"):
        GaussNewtonPose(prior_strength=-1.0)
    with pytest.raises(ValueError, match="prior_strength"):
        GaussNewtonPose(prior_strength=float("nan"))
    with pytest.raises(ValueError, match="prior_sigmas"):
        GaussNewtonPose(prior_sigmas=(0.05, 0.0))


def test_with_huber_the_prior_is_relative_to_the_weight_after_the_kernel():
    # Reference: at its fixed point, Huber IRLS with a prior is the plain weighted MAP problem with
    # the kernel's weights w_i * min(1, delta / |r_i|) frozen at the solution, whose prior scales
    # with the sum of those weights. A noisy flow (3 px, delta 1 px) leaves most points beyond delta.
    points, targets, K, T_gt, T_init = make_scene(2, 300, seed=31, noise_px=3.0)
    w = torch.ones(2, 300, dtype=F64)
    layer = dict(iterations=60, prior_strength=0.3, damping=0.0, tolerance=0.0, jacobian_dtype=F64)
    robust, _ = GaussNewtonPose(huber_delta=1.0, **layer)(points, targets, w, all_true(2, 300), K, T_init)
    uv, _, _ = project_points(points, robust, K)
    kernel = torch.clamp(1.0 / (targets - uv).norm(dim=-1), max=1.0)
    assert kernel.mean() < 0.6  # the kernel is active on most points
    frozen, _ = GaussNewtonPose(**layer)(points, targets, w * kernel, all_true(2, 300), K, T_init)
    assert (se3_log(inverse_transform(frozen) @ robust)).abs().max() < 1e-7
