"""The pose layer's inference fast path against its full, float64, fixed-iteration path.

Without autograd ``GaussNewtonPose()`` stops early (``tolerance``), builds its Jacobian in
float32 and skips the input masking when nothing needs masking; with autograd it unrolls
every step in float64. The oracle is the same layer with every shortcut off.
"""

from __future__ import annotations

import torch
from pose_scenes import F64, all_true, make_scene

from dxq_lightning.geometry import inverse_transform, se3_log
from dxq_lightning.model.gauss_newton import GaussNewtonPose


def oracle(*args):
    """Ten float64 steps, no early stop: converged to ~1e-12 from the paper's range."""
    layer = GaussNewtonPose(iterations=10, tolerance=0.0, jacobian_dtype=torch.float64)
    with torch.no_grad():
        return layer(*args)


def largest_difference(T_a, T_b):
    """Largest translation (m) and rotation (rad) component of ``log(T_a^-1 T_b)``."""
    xi = se3_log(inverse_transform(T_a) @ T_b).abs()
    return xi[:, :3].max().item(), xi[:, 3:].max().item()


def test_default_inference_gives_the_converged_pose_in_three_float32_steps(monkeypatch):
    points, targets, K, _, T_init = make_scene(6, 400, seed=7, noise_px=0.5)
    weights, mask = torch.ones(6, 400, dtype=F64), all_true(6, 400)
    args = (points, targets, weights, mask, K, T_init)
    T_ref, diag_ref = oracle(*args)
    builds = []
    original = GaussNewtonPose._normal_equations

    def recording(self, problem, T):
        builds.append(problem.jacobian_dtype)
        return original(self, problem, T)

    monkeypatch.setattr(GaussNewtonPose, "_normal_equations", recording)
    with torch.no_grad():
        T_fast, diag = GaussNewtonPose()(*args)
    assert builds == [torch.float32] * 3  # one chunk, three steps, float32 Jacobian
    dt, dr = largest_difference(T_ref, T_fast)
    assert dt < 1e-5 and dr < 1e-5  # within the 1e-4 tolerance's bound, far below the noise
    torch.testing.assert_close(diag["rms_px"], diag_ref["rms_px"], rtol=1e-6, atol=0)
    torch.testing.assert_close(diag["effective_points"], diag_ref["effective_points"])


def test_masked_and_clean_inputs_give_the_same_pose_and_gradient():
    """Padding (the masked path) must not change the result or the gradient of the real points."""
    points, targets, K, _, T_init = make_scene(3, 200, seed=11, noise_px=0.5)
    weights = torch.rand(3, 200, generator=torch.Generator().manual_seed(0), dtype=F64) + 0.5
    pad = 50
    padded = [torch.cat([x, torch.full((3, pad, x.shape[-1]), float("nan"), dtype=F64)], 1) for x in (points, targets)]
    padded_w = torch.cat([weights, torch.full((3, pad), float("nan"), dtype=F64)], 1)
    padded_mask = torch.cat([all_true(3, 200), torch.zeros(3, pad, dtype=torch.bool)], 1)

    clean_t = targets.clone().requires_grad_()
    T_clean, _ = GaussNewtonPose()(points, clean_t, weights, all_true(3, 200), K, T_init)
    T_clean.sum().backward()
    padded_t = padded[1].clone().requires_grad_()
    T_pad, _ = GaussNewtonPose()(padded[0], padded_t, padded_w, padded_mask, K, T_init)
    T_pad.sum().backward()
    torch.testing.assert_close(T_pad, T_clean, atol=1e-12, rtol=0)
    torch.testing.assert_close(padded_t.grad[:, :200], clean_t.grad, atol=1e-12, rtol=1e-9)
    assert (padded_t.grad[:, 200:] == 0).all()


def test_differentiable_path_unrolls_float64_and_matches_finite_differences():
    points, targets, K, _, T_init = make_scene(2, 60, seed=3, noise_px=0.3)
    weights, mask = torch.ones(2, 60, dtype=F64), all_true(2, 60)
    layer = GaussNewtonPose(iterations=4)

    def f(t):
        return layer(points, t, weights, mask, K, T_init)[0]

    assert torch.autograd.gradcheck(f, (targets.clone().requires_grad_(),), eps=1e-6, atol=1e-6)
