"""Flow and geodesic losses against hand-computed values and their minimisers."""

from __future__ import annotations

import math

import pytest
import scipy.optimize
import torch

from dxq_lightning.geometry import euler_to_matrix, make_transform, sample_perturbation, se3_exp
from dxq_lightning.training.losses import DXQLoss, flow_loss, geodesic_loss

F64 = torch.float64


def tiny_problem():
    """B=1, 1x2 image: pixel 0 valid, pixel 1 masked out (with garbage)."""
    flow_gt = torch.tensor([[[[1.0, 100.0]], [[-2.0, 100.0]]]], dtype=F64)  # (1, 2, 1, 2)
    mask = torch.tensor([[[[True, False]]]])
    f1 = torch.tensor([[[[0.0, float("nan")]], [[0.0, 7.0]]]], dtype=F64)  # e = (1, 2)
    f2 = torch.tensor([[[[0.5, 3.0]], [[-1.0, 7.0]]]], dtype=F64)  # e = (0.5, 1)
    s1 = torch.tensor([[[[2.0, float("nan")]], [[4.0, 0.0]]]], dtype=F64)
    s2 = torch.tensor([[[[0.5, 1.0]], [[1.0, 1.0]]]], dtype=F64)
    return [f1, f2], [s1, s2], flow_gt, mask


def test_plain_l1_with_gamma_weights():
    flows, _, flow_gt, mask = tiny_problem()
    loss, parts = flow_loss(flows, None, flow_gt, mask, gamma=0.8, uncertainty="none")
    expected = 0.8 * (1 + 2) + 1.0 * (0.5 + 1)  # gamma^(N-i): 0.8 for i=1, 1 for i=N=2
    assert loss.item() == pytest.approx(expected)
    assert parts["flow_l1"].item() == pytest.approx(1.5)
    assert parts["flow_epe"].item() == pytest.approx(math.sqrt(0.25 + 1))
    assert parts["valid_pixels"].item() == 1


def test_laplace_and_paper_closed_forms():
    flows, sigmas, flow_gt, mask = tiny_problem()
    laplace, parts = flow_loss(flows, sigmas, flow_gt, mask, gamma=0.5, uncertainty="laplace")
    l1 = (1 / 2 + math.log(2)) + (2 / 4 + math.log(4))
    l2 = (0.5 / 0.5 + math.log(0.5)) + (1 / 1 + math.log(1))
    assert laplace.item() == pytest.approx(0.5 * l1 + l2)
    assert parts["sigma_mean"].item() == pytest.approx(0.75)
    paper, _ = flow_loss(flows, sigmas, flow_gt, mask, gamma=0.5, uncertainty="paper")
    p1 = (1 / 2 + 2) + (2 / 4 + 4)
    p2 = (0.5 / 0.5 + 0.5) + (1 / 1 + 1)
    assert paper.item() == pytest.approx(0.5 * p1 + p2)


def test_mean_over_valid_pixels_of_the_batch():
    flows, _, flow_gt, mask = tiny_problem()
    # A second frame with two valid pixels of error (3, 0): the mean is over 3 pixels.
    gt2 = torch.zeros(1, 2, 1, 2, dtype=F64)
    f2 = torch.zeros(1, 2, 1, 2, dtype=F64)
    f2[:, 0] = 3.0
    loss, parts = flow_loss(
        [torch.cat([flows[-1], f2])],
        None,
        torch.cat([flow_gt, gt2]),
        torch.cat([mask, torch.ones(1, 1, 1, 2, dtype=torch.bool)]),
        uncertainty="none",
    )
    assert loss.item() == pytest.approx((1.5 + 3 + 3) / 3)
    assert parts["valid_pixels"].item() == 3


@pytest.mark.parametrize("mode,argmin", [("laplace", lambda e: e), ("paper", lambda e: math.sqrt(e))])
def test_minimiser_of_sigma(mode, argmin):
    e = 2.7
    flow_gt = torch.full((1, 2, 1, 1), e, dtype=F64)
    flow = torch.zeros_like(flow_gt)
    mask = torch.ones(1, 1, 1, 1, dtype=torch.bool)

    def loss_at(s):
        return flow_loss([flow], [torch.full_like(flow, s)], flow_gt, mask, uncertainty=mode)[0].item()

    found = scipy.optimize.minimize_scalar(
        loss_at, bounds=(0.05, 6.0), method="bounded", options={"xatol": 1e-7}
    )
    assert found.x == pytest.approx(argmin(e), abs=1e-5)
    # A grid check as well: no lower value anywhere on [0.05, 6].
    assert min(loss_at(s) for s in torch.linspace(0.05, 6.0, 200).tolist()) >= found.fun - 1e-12


def test_masked_and_excluded_pixels_are_ignored():
    flows, sigmas, flow_gt, mask = tiny_problem()
    ref, _ = flow_loss(flows, sigmas, flow_gt, mask)
    # Changing anything at the masked pixel does not matter ...
    flows2 = [f.clone() for f in flows]
    for f in flows2:
        f[..., 1] = -1e6
    assert flow_loss(flows2, sigmas, flow_gt, mask)[0].item() == pytest.approx(ref.item())
    # ... and with max_flow a valid pixel with a huge ground truth is dropped too.
    full = torch.ones_like(mask)
    flows = [f.nan_to_num() for f in flows]
    sigmas = [s.nan_to_num(1.0).clamp(min=0.5) for s in sigmas]
    loss_all, _ = flow_loss(flows, sigmas, flow_gt, full, uncertainty="paper")
    loss_cut, parts = flow_loss(flows, sigmas, flow_gt, full, uncertainty="paper", max_flow=50.0)
    loss_masked, _ = flow_loss(flows, sigmas, flow_gt, mask, uncertainty="paper")
    assert loss_cut.item() == pytest.approx(loss_masked.item())
    assert math.isfinite(loss_all.item()) and loss_all.item() > 10 * loss_cut.item()
    assert parts["valid_pixels"].item() == 1


def test_no_valid_pixel_gives_zero_and_finite_gradient():
    flows, sigmas, flow_gt, mask = tiny_problem()
    flows = [f.nan_to_num().requires_grad_() for f in flows]
    loss, parts = flow_loss(flows, sigmas, flow_gt, torch.zeros_like(mask))
    assert loss.item() == 0.0 and parts["valid_pixels"].item() == 0
    loss.backward()
    assert all(torch.isfinite(f.grad).all() and (f.grad == 0).all() for f in flows)


def test_flow_loss_rejects_missing_uncertainty():
    flows, _, flow_gt, mask = tiny_problem()
    with pytest.raises(ValueError, match="uncertainty"):
        flow_loss(flows, None, flow_gt, mask, uncertainty="laplace")
    with pytest.raises(ValueError, match="uncertainty must be one of"):
        flow_loss(flows, None, flow_gt, mask, uncertainty="gaussian")


def test_geodesic_zero_for_equal_poses_with_finite_gradient():
    T = se3_exp(torch.tensor([[0.1, -0.2, 0.3, 0.02, -0.01, 0.03]], dtype=F64)).repeat(2, 1, 1)
    T_pred = T.clone().requires_grad_()
    loss = geodesic_loss(T_pred, T)
    assert loss.item() == pytest.approx(0.0, abs=1e-12)
    loss.backward()
    assert torch.isfinite(T_pred.grad).all()
    # Through a twist parametrisation (how the pose layer feeds it), at exactly zero.
    xi = torch.zeros(2, 6, dtype=F64, requires_grad=True)
    geodesic_loss(T @ se3_exp(xi), T).backward()
    assert torch.isfinite(xi.grad).all()


def test_geodesic_hand_values():
    eye = torch.eye(4, dtype=F64)[None]
    t = torch.tensor([[0.03, -0.04, 0.12]], dtype=F64)
    T_t = make_transform(torch.eye(3, dtype=F64)[None], t)
    assert geodesic_loss(T_t, eye).item() == pytest.approx(0.19)
    assert geodesic_loss(eye, T_t, translation_weight=2.0).item() == pytest.approx(0.38)
    R = euler_to_matrix(torch.tensor([[0.0, 0.0, math.radians(3.0)]], dtype=F64))
    T_r = make_transform(R, torch.zeros(1, 3, dtype=F64))
    assert geodesic_loss(eye, T_r).item() == pytest.approx(math.radians(3.0))
    assert geodesic_loss(eye, T_r, rotation_weight=0.5).item() == pytest.approx(math.radians(1.5))
    # Batch mean.
    both = geodesic_loss(torch.cat([eye, eye]), torch.cat([T_t, T_r]))
    assert both.item() == pytest.approx((0.19 + math.radians(3.0)) / 2)


def test_geodesic_gradcheck_near_identity_and_float32_autocast():
    T_gt = sample_perturbation(3, generator=torch.Generator().manual_seed(1))

    def f(xi):
        return geodesic_loss(T_gt @ se3_exp(xi), T_gt)

    xi = torch.tensor([[1e-3, -2e-3, 5e-4, 1e-4, -3e-4, 2e-4]] * 3, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (xi,))
    T32 = (T_gt @ se3_exp(torch.full((3, 6), 1e-4, dtype=F64))).float()
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        out = geodesic_loss(T32, T_gt.float())
    assert out.dtype == torch.float32
    assert out.item() == pytest.approx(6e-4, rel=1e-3)


def test_dxq_loss_combines_terms():
    flows, _, flow_gt, mask = tiny_problem()
    eye = torch.eye(4, dtype=F64)[None]
    T_t = make_transform(torch.eye(3, dtype=F64)[None], torch.tensor([[0.1, 0.0, 0.0]], dtype=F64))
    module = DXQLoss(flow_weight=2.0, geodesic_weight=10.0, uncertainty="none")
    total, parts = module(flows, None, flow_gt, mask, T_t, eye)
    l_f = flow_loss(flows, None, flow_gt, mask, uncertainty="none")[0].item()
    assert total.item() == pytest.approx(2.0 * l_f + 10.0 * 0.1)
    assert parts["geodesic_loss"].item() == pytest.approx(0.1)
    assert all("/" not in key for key in parts)
    flow_only, parts = module(flows, None, flow_gt, mask)
    assert flow_only.item() == pytest.approx(2.0 * l_f) and "geodesic_loss" not in parts


def test_beta_nll_gives_the_flow_the_l1_gradient_and_keeps_the_minimiser():
    """nll_beta=1: d loss / d flow = sign(e) / n (as plain L1); d loss / d sigma = 0 still at sigma = |e|."""
    gt = torch.tensor([[[[3.0, -2.0]], [[0.5, 1.0]]]])  # (1, 2, 1, 2)
    mask = torch.ones(1, 1, 1, 2, dtype=torch.bool)
    flow = torch.zeros_like(gt, requires_grad=True)
    sigma = torch.full_like(gt, 4.0, requires_grad=True)
    loss, _ = flow_loss([flow], [sigma], gt, mask, uncertainty="laplace", nll_beta=1.0)
    loss.backward()
    torch.testing.assert_close(flow.grad, -torch.sign(gt) / 2)  # 2 valid pixels
    plain_flow = torch.zeros_like(gt, requires_grad=True)
    plain, _ = flow_loss([plain_flow], None, gt, mask, uncertainty="none")
    plain.backward()
    torch.testing.assert_close(flow.grad, plain_flow.grad)
    at_optimum = gt.abs().clone().requires_grad_(True)
    loss, _ = flow_loss([torch.zeros_like(gt)], [at_optimum], gt, mask, uncertainty="laplace", nll_beta=1.0)
    loss.backward()
    torch.testing.assert_close(at_optimum.grad, torch.zeros_like(gt))


def test_feature_matching_loss_matches_a_hand_computed_cross_entropy():
    from dxq_lightning.training.losses import feature_matching_loss

    torch.manual_seed(0)
    B, C, h, w, s = 1, 4, 3, 4, 2
    f_depth, f_rgb = torch.randn(B, C, h, w), torch.randn(B, C, h, w)
    flow = torch.zeros(B, 2, h * s, w * s)
    mask = torch.zeros(B, 1, h * s, w * s, dtype=torch.bool)
    # one cell (row 1, col 1) holds two points with flows (1.0, 0.5) and (2.0, 0.5) px -> mean (1.5, 0.5) px
    mask[0, 0, 2, 2] = mask[0, 0, 3, 3] = True
    flow[0, :, 2, 2] = torch.tensor([1.0, 0.5])
    flow[0, :, 3, 3] = torch.tensor([2.0, 0.5])
    loss = feature_matching_loss(f_depth, f_rgb, flow, mask)
    # target in cells: (x, y) = (1 + 0.75, 1 + 0.25): bilinear weights over (1,1), (2,1), (1,2), (2,2)
    logits = f_depth[0, :, 1, 1] @ f_rgb[0].flatten(1) / C**0.5
    log_p = torch.log_softmax(logits, 0)
    expected = -(
        0.25 * 0.75 * log_p[1 * w + 1]
        + 0.75 * 0.75 * log_p[1 * w + 2]
        + 0.25 * 0.25 * log_p[2 * w + 1]
        + 0.75 * 0.25 * log_p[2 * w + 2]
    )
    torch.testing.assert_close(loss, expected)
    # perfectly matching features make it small; no ground truth gives 0, not NaN
    sharp = torch.zeros(B, 12, h, w)
    sharp_rgb = torch.zeros(B, 12, h, w)
    for i in range(h * w):
        sharp_rgb[0, i, i // w, i % w] = 40.0
    sharp[0, 1 * w + 2, 1, 1] = 40.0
    flow[0, :, 2, 2] = flow[0, :, 3, 3] = torch.tensor([2.0, 0.0])
    assert feature_matching_loss(sharp, sharp_rgb, flow, mask) < 1e-3
    assert feature_matching_loss(f_depth, f_rgb, flow, torch.zeros_like(mask)) == 0
