"""The uncertainty gate: hand-checked ranks and weights, and the pose it lets Gauss-Newton recover."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pose_scenes import F64, all_true, make_scene, max_errors

from dxq_lightning.model.gate import weights_from_uncertainty
from dxq_lightning.model.gauss_newton import GaussNewtonPose


def test_the_gate_is_importable_from_its_old_places():
    import dxq_lightning.model as model
    import dxq_lightning.model.gauss_newton as gauss_newton

    assert model.weights_from_uncertainty is weights_from_uncertainty
    assert gauss_newton.weights_from_uncertainty is weights_from_uncertainty


def test_gated_rank_keeps_the_more_certain_half():
    sigma = torch.tensor([[5.0, 1.0, 9.0, 3.0, 7.0, 2.0, 8.0, 4.0, 6.0, 10.0]])
    mask = torch.ones(1, 10, dtype=torch.bool)
    w = weights_from_uncertainty(sigma, mask, mode="gated")
    assert w.tolist() == [[1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0]]  # sigma 1..5
    # Masked points neither count nor get weight; the rest re-ranks (n_valid = 7).
    mask[0, [1, 5, 9]] = False  # drop sigma 1, 2, 10
    w = weights_from_uncertainty(sigma, mask, mode="gated")
    assert w.tolist() == [[1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]]  # ranks 0..2 of 7
    # (B, N, 2): the mean of the components is what is ranked.
    sigma2 = torch.tensor([[[1.0, 9.0], [4.0, 4.0], [3.0, 1.0], [8.0, 8.0]]])  # means 5, 4, 2, 8
    w = weights_from_uncertainty(sigma2, torch.ones(1, 4, dtype=torch.bool), mode="gated")
    assert w.tolist() == [[0.0, 1.0, 1.0, 0.0]]  # ranks 2, 1, 0, 3 -> /3 -> 0.67, 0.33, 0, 1


def test_gated_minmax_and_threshold():
    sigma = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]]) + 1.0
    mask = torch.ones(1, 11, dtype=torch.bool)
    w = weights_from_uncertainty(sigma, mask, mode="gated", normalisation="minmax")
    assert w.tolist() == [[1.0] * 5 + [0.0] * 6]  # (s - 1) / 10 < 0.5
    skewed = torch.tensor([[1.0, 1.1, 1.2, 1.3, 100.0]])
    w = weights_from_uncertainty(
        skewed, torch.ones(1, 5, dtype=torch.bool), mode="gated", normalisation="minmax"
    )
    assert w.tolist() == [[1.0, 1.0, 1.0, 1.0, 0.0]]  # min-max depends on the extremes
    w = weights_from_uncertainty(skewed, torch.ones(1, 5, dtype=torch.bool), mode="gated", threshold=0.8)
    assert w.tolist() == [[1.0, 1.0, 1.0, 1.0, 0.0]]  # ranks /4: 0, .25, .5, .75, 1
    flat = torch.full((1, 4), 2.0)
    w = weights_from_uncertainty(
        flat, torch.ones(1, 4, dtype=torch.bool), mode="gated", normalisation="minmax"
    )
    assert w.tolist() == [[1.0] * 4]


def test_weighted_is_inverse_variance_relative_to_geometric_mean():
    g = torch.Generator().manual_seed(25)
    sigma = (0.5 + torch.rand(2, 30, 2, generator=g, dtype=F64)).requires_grad_()
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[1, 20:] = False
    w = weights_from_uncertainty(sigma, mask)
    for b, n in ((0, 30), (1, 20)):
        s = sigma[b, :n].detach()
        ref = torch.exp(torch.log(s).mean())
        torch.testing.assert_close(w[b, :n], (ref / s) ** 2)
    assert (w[1, 20:] == 0).all()
    torch.testing.assert_close(weights_from_uncertainty(sigma * 7.0, mask), w)
    w.sum().backward()
    assert torch.isfinite(sigma.grad).all() and (sigma.grad[0] != 0).all()
    # Bounded: one point 1000x less certain than the rest is clamped to 1e-3.
    s = torch.ones(1, 10, dtype=F64)
    s[0, 0] = 1000.0
    w = weights_from_uncertainty(s, torch.ones(1, 10, dtype=torch.bool))
    assert w[0, 0].item() == pytest.approx(1e-3)


def test_gated_weights_recover_the_pose_when_sigma_flags_outliers():
    points, targets, K, T_gt, T_init = make_scene(2, 400, seed=26, noise_px=0.3)
    g = torch.Generator().manual_seed(27)
    outlier = torch.rand(2, 400, generator=g) < 0.3
    targets = torch.where(outlier.unsqueeze(-1), targets + 30.0, targets)
    sigma = torch.where(outlier, 5.0, 0.5) * (1 + 0.1 * torch.rand(2, 400, generator=g, dtype=F64))
    mask = all_true(2, 400)
    gated = weights_from_uncertainty(sigma, mask, mode="gated")
    assert not (gated.bool() & outlier).any()  # the kept half holds no outlier
    weighted = weights_from_uncertainty(sigma, mask, mode="weighted")
    for w in (gated, weighted):
        T_pred, _ = GaussNewtonPose()(points, targets, w, mask, K, T_init)
        assert max_errors(T_pred, T_gt)[0] < 0.05


def test_per_axis_gate_ranks_each_component_on_its_own_sigma():
    g = torch.Generator().manual_seed(40)
    sigma = 0.5 + torch.rand(2, 9, 2, generator=g, dtype=F64) * 5
    mask = all_true(2, 9)
    mask[1, 7:] = False
    w = weights_from_uncertainty(sigma, mask, mode="gated", per_axis=True)
    assert w.shape == (2, 9, 2)
    for b, n in ((0, 9), (1, 7)):
        for c in range(2):
            ranks = np.argsort(np.argsort(sigma[b, :n, c].numpy(), kind="stable"), kind="stable")
            np.testing.assert_array_equal(w[b, :n, c].numpy(), (ranks / (n - 1) < 0.5).astype(float))
    assert (w[1, 7:] == 0).all()
    with pytest.raises(ValueError, match="per_axis"):
        weights_from_uncertainty(sigma[..., 0], mask, mode="gated", per_axis=True)


def test_per_axis_gate_recovers_the_pose_when_each_axis_is_corrupted_on_other_points():
    # u is wrong (and uncertain) on one set of points, v on another: a joint gate on the mean sigma
    # keeps corrupted components, the per-axis gate drops exactly them.
    points, targets, K, T_gt, T_init = make_scene(2, 400, seed=41, noise_px=0.3)
    g = torch.Generator().manual_seed(42)
    bad_u = torch.rand(2, 400, generator=g) < 0.4
    bad_v = ~bad_u & (torch.rand(2, 400, generator=g) < 0.6)
    targets = targets.clone()
    targets[..., 0] = torch.where(bad_u, targets[..., 0] + 25.0, targets[..., 0])
    targets[..., 1] = torch.where(bad_v, targets[..., 1] - 25.0, targets[..., 1])
    sigma = torch.stack((torch.where(bad_u, 8.0, 0.5), torch.where(bad_v, 8.0, 0.5)), dim=-1).to(F64)
    sigma = sigma * (1 + 0.1 * torch.rand(2, 400, 2, generator=g, dtype=F64))
    mask = all_true(2, 400)
    per_axis = weights_from_uncertainty(sigma, mask, mode="gated", per_axis=True)
    joint = weights_from_uncertainty(sigma, mask, mode="gated")
    T_axis, _ = GaussNewtonPose()(points, targets, per_axis, mask, K, T_init)
    T_joint, _ = GaussNewtonPose()(points, targets, joint, mask, K, T_init)
    assert max_errors(T_axis, T_gt)[0] < 0.05
    assert max_errors(T_joint, T_gt)[0] > 5 * max_errors(T_axis, T_gt)[0]
