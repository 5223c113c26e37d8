"""Projection (three layouts) against OpenCV and by hand; the renderer's z-buffer and flow by construction.

The renderer against a per-point loop is in test_geometry_rasterize_paths.py.
"""

import math

import cv2
import numpy as np
import pytest
import torch

from dxq_lightning.geometry import (
    MIN_DEPTH,
    inverse_transform,
    project_points,
    project_rows,
    render_calibration_targets,
    sample_perturbation,
    se3_exp,
)
from dxq_lightning.geometry.numpy_projection import nearest_pixels_numpy, project_numpy
from dxq_lightning.geometry.projection import project_subset_rows

KITTI_K = torch.tensor([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]], dtype=torch.float64)
# LiDAR x forward, y left, z up -> camera x right, y down, z forward.
AXES = torch.tensor([[0, -1, 0, 0.0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]], dtype=torch.float64)


def _street_points(n, seed, behind=0.1):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64) * 45 + 3  # forward
    y = (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * x * 0.6
    z = (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * 2.0
    pts = torch.stack([x, y, z], -1)
    n_behind = int(n * behind)
    pts[:n_behind, 0] *= -1  # some points behind the camera
    return pts


def _three_layouts(points, T, K):
    """``(uv (N, 2), inv_depth (N,), valid (N,))`` of one scan ``(N, 3)`` from every projection we ship."""
    uv, inv, valid = project_points(points[None], T[None], K[None])
    yield "project_points", uv[0], inv[0], valid[0]
    uv, inv, valid = project_rows(points[None], K[None], T[None])
    yield "project_rows", uv[0].T, inv[0], valid[0]
    uv, z, front = project_numpy(points.numpy(), T.numpy(), K.numpy())
    inv = np.where(front, 1.0 / np.where(front, z, 1.0), 0.0)
    yield "project_numpy", torch.from_numpy(uv), torch.from_numpy(inv), torch.from_numpy(front)


def test_projection_matches_cv2_project_points():
    pts = _street_points(500, seed=0, behind=0.0)
    T = AXES @ se3_exp(torch.tensor([[0.03, -0.02, 0.05, 0.01, -0.02, 0.015]], dtype=torch.float64))[0]
    rvec, _ = cv2.Rodrigues(T[:3, :3].numpy())
    ref, _ = cv2.projectPoints(pts.numpy(), rvec, T[:3, 3].numpy(), KITTI_K.numpy(), None)
    z = (pts @ T[:3, :3].T + T[:3, 3])[:, 2]
    for name, uv, inv_depth, valid in _three_layouts(pts, T, KITTI_K):
        assert valid.all(), name
        np.testing.assert_allclose(uv.numpy(), ref[:, 0, :], atol=1e-8, err_msg=name)
        np.testing.assert_allclose(inv_depth.numpy(), (1 / z).numpy(), rtol=1e-12, err_msg=name)


def test_projection_honours_a_skewed_K():
    K = torch.tensor([[700.0, 3.0, 600.0], [0.0, 710.0, 180.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    points = torch.tensor([[1.0, 2.0, 10.0], [-3.0, 0.5, 20.0]], dtype=torch.float64)
    # by hand: u = (700 x + 3 y + 600 z) / z, v = (710 y + 180 z) / z
    expected = torch.tensor([[670.6, 322.0], [495.075, 197.75]], dtype=torch.float64)
    for name, uv, _, _ in _three_layouts(points, torch.eye(4, dtype=torch.float64), K):
        torch.testing.assert_close(uv, expected, rtol=0, atol=1e-9, msg=name)


def test_points_behind_camera_are_invalid_and_finite():
    pts = _street_points(200, seed=1, behind=0.5)
    z = (pts @ AXES[:3, :3].T + AXES[:3, 3])[:, 2]
    assert MIN_DEPTH == 0.1
    for name, uv, inv_depth, valid in _three_layouts(pts, AXES, KITTI_K):
        assert torch.equal(valid, z > 0.1), name
        assert torch.isfinite(uv).all() and torch.isfinite(inv_depth).all(), name
        assert (inv_depth[~valid] == 0).all(), name


def test_projection_gradients_are_finite_behind_camera():
    for layout in ("points", "rows"):
        pts = _street_points(50, seed=2, behind=0.5)[None].requires_grad_(True)
        if layout == "points":
            uv, inv_depth, valid = project_points(pts, AXES[None], KITTI_K[None])
            (uv[valid].sum() + inv_depth.sum()).backward()
        else:
            uv, inv_depth, valid = project_rows(pts, KITTI_K[None], AXES[None])
            (uv.transpose(1, 2)[valid].sum() + inv_depth.sum()).backward()
        assert torch.isfinite(pts.grad).all() and pts.grad.abs().sum() > 0, layout


def test_subset_rows_equal_the_full_rows():
    g = torch.Generator().manual_seed(8)
    points = (torch.rand(2, 500, 3, generator=g, dtype=torch.float64) - 0.5) * 40
    K = torch.tensor([[[700.0, 0.5, 600.0], [0.0, 710.0, 180.0], [0.0, 0.0, 1.0]]], dtype=torch.float64).repeat(2, 1, 1)
    subset = torch.nonzero(torch.rand(2 * 500, generator=g) < 0.3).squeeze(1)  # b * N + n, sorted
    for T in (sample_perturbation(2, generator=g), sample_perturbation(2, generator=g)):
        uv, inv, valid = project_rows(points, K, T)
        assert (~valid).any() and valid.any()
        uv_s, inv_s, valid_s = project_subset_rows(points, K, T, subset // 500, subset)
        torch.testing.assert_close(uv_s.T, uv.transpose(1, 2).reshape(-1, 2)[subset], rtol=1e-12, atol=1e-9)
        assert torch.equal(valid_s, valid.reshape(-1)[subset])
        torch.testing.assert_close(inv_s, inv.reshape(-1)[subset], rtol=1e-12, atol=0)


def test_nearest_pixels_numpy_by_hand():
    uv = np.array([[-0.5, 0.0], [-0.51, 0.0], [3.49, 1.5], [3.5, 0.0], [0.0, 2.49], [np.nan, 0.0], [np.inf, 1.0]])
    col_row, inside = nearest_pixels_numpy(uv, 3, 4)  # H = 3, W = 4
    np.testing.assert_array_equal(inside, [True, False, True, False, True, False, False])
    np.testing.assert_array_equal(col_row[inside], [[0, 0], [3, 2], [0, 2]])


def test_zbuffer_ties_go_to_lowest_index_and_depth_is_differentiable():
    # K = I, T = I: uv = (x, y) / z. A and B tie at pixel (2, 1), C owns (0, 0).
    points = torch.tensor([[[4.0, 2.0, 2.0], [4.4, 1.8, 2.0], [0.0, 0.0, 5.0]]], dtype=torch.float64)
    points.requires_grad_(True)
    eye = torch.eye(4, dtype=torch.float64)[None]
    t = render_calibration_targets(points, torch.eye(3, dtype=torch.float64)[None], eye, eye, 3, 4)
    assert t.winner[0, 1, 2] == 0 and t.winner[0, 0, 0] == 2 and (t.winner >= 0).sum() == 2
    assert t.depth[0, 0, 1, 2] == 0.5 and t.depth[0, 0, 0, 0] == 0.2
    t.depth.sum().backward()  # d(1/z)/dz = -1/z^2 for the owners, nothing for B
    expected = torch.tensor([[[0, 0, -0.25], [0, 0, 0], [0, 0, -0.04]]], dtype=torch.float64)
    torch.testing.assert_close(points.grad, expected)


def test_calibration_flow_moves_init_pixels_onto_gt_pixels():
    pts = _street_points(4000, seed=4)[None].expand(3, -1, -1).contiguous()
    T_gt = AXES.expand(3, 4, 4)
    T_init = T_gt @ inverse_transform(sample_perturbation(3, generator=torch.Generator().manual_seed(5)))
    H, W = 375, 1242
    t = render_calibration_targets(pts, KITTI_K.expand(3, 3, 3), T_gt, T_init, H, W)
    assert t.mask.sum() > 500
    for b in range(3):
        rows, cols = torch.nonzero(t.mask[b, 0], as_tuple=True)
        idx = t.winner[b, rows, cols].numpy()
        ref = {}
        for name, T in (("init", T_init[b]), ("gt", T_gt[b])):
            rvec, _ = cv2.Rodrigues(T[:3, :3].numpy())
            ref[name] = cv2.projectPoints(pts[b, idx].numpy(), rvec, T[:3, 3].numpy(), KITTI_K.numpy(), None)[0][:, 0]
        moved = ref["init"] + t.flow[b, :, rows, cols].T.numpy()
        np.testing.assert_allclose(moved, ref["gt"], atol=1e-8, rtol=0)
        # and the winners really sit at those pixels in the miscalibrated image
        np.testing.assert_array_equal(np.floor(ref["init"][:, 0] + 0.5), cols.numpy())
        np.testing.assert_array_equal(np.floor(ref["init"][:, 1] + 0.5), rows.numpy())
    assert (t.flow[~t.mask.expand(-1, 2, -1, -1)] == 0).all()


def test_flow_is_zero_without_perturbation():
    pts = _street_points(1000, seed=6)[None]
    t = render_calibration_targets(pts, KITTI_K[None], AXES[None], AXES[None], 375, 1242)
    assert t.mask.any() and (t.flow == 0).all()


def test_sample_perturbation_ranges_and_reproducibility():
    dT = sample_perturbation(2000, 0.1, 5.0, generator=torch.Generator().manual_seed(7))
    again = sample_perturbation(2000, 0.1, 5.0, generator=torch.Generator().manual_seed(7))
    assert torch.equal(dT, again)
    t = dT[:, :3, 3]
    assert t.abs().max() <= 0.1 and t.abs().max() > 0.099
    from dxq_lightning.geometry import matrix_to_euler

    euler = torch.rad2deg(matrix_to_euler(dT[:, :3, :3]))
    assert euler.abs().max() <= 5.0 + 1e-9 and euler.abs().max() > 4.99
    # uniform per axis: mean ~0, variance ~ a^2/3
    assert t.mean(0).abs().max() < 0.01
    torch.testing.assert_close(t.var(0), torch.full((3,), 0.01 / 3, dtype=torch.float64), rtol=0.1, atol=0)
    with pytest.raises(ValueError, match="ranges must be >= 0"):
        sample_perturbation(1, max_translation=-1.0)


def test_calibration_targets_visibility_padding_and_gather():
    from dxq_lightning.geometry import gather_pixels

    pts = _street_points(3000, seed=8)[None].expand(2, -1, -1).clone()
    point_mask = torch.ones(2, 3000, dtype=torch.bool)
    point_mask[1, 1500:] = False
    pts[1, 1500:] = torch.tensor([10.0, 0.0, 0.0], dtype=torch.float64)  # padding in plain view
    T_gt = AXES.expand(2, 4, 4)
    T_init = T_gt @ inverse_transform(sample_perturbation(2, generator=torch.Generator().manual_seed(9)))
    K = KITTI_K.expand(2, 3, 3)
    t = render_calibration_targets(pts, K, T_gt, T_init, 375, 1242, point_mask=point_mask)
    assert not t.visible[1, 1500:].any()  # padding never owns a pixel
    # every visible point is the winner of its own pixel, and their count equals the mask count
    for b in range(2):
        idx = torch.nonzero(t.visible[b]).squeeze(1)
        assert torch.equal(t.winner[b].view(-1)[t.pixel[b, idx]], idx)
        assert int(t.visible[b].sum()) == int(t.mask[b].sum())
    # reading the flow image back at the points' pixels gives uv_gt - uv_init
    per_point = gather_pixels(t.flow, t.pixel)
    vis = t.visible
    torch.testing.assert_close(per_point[vis], (t.uv_gt - t.uv_init)[vis], atol=1e-9, rtol=0)


def _brute_force_depth_and_flow(points, K, T_gt, T_init, H, W, keep):
    """One point at a time, float64: z-buffer on T_init (ties: lowest index), flow of the owners."""
    depth, owner = np.zeros((H, W)), -np.ones((H, W), dtype=int)
    flow, mask = np.zeros((2, H, W)), np.zeros((H, W), dtype=bool)
    uv, landed = {}, 0
    for i, p in enumerate(points):
        x = T_init[:3, :3] @ p + T_init[:3, 3]
        if not keep[i] or x[2] <= 0.1:
            continue
        u, v = (K @ x)[:2] / x[2]
        c, r = math.floor(u + 0.5), math.floor(v + 0.5)
        landed += 0 <= c < W and 0 <= r < H
        if 0 <= c < W and 0 <= r < H and 1.0 / x[2] > depth[r, c]:
            depth[r, c], owner[r, c], uv[i] = 1.0 / x[2], i, (u, v)
    for r, c in zip(*np.nonzero(owner >= 0)):
        i = owner[r, c]
        x = T_gt[:3, :3] @ points[i] + T_gt[:3, 3]
        if x[2] > 0.1:
            flow[:, r, c] = (K @ x)[:2] / x[2] - np.array(uv[i])
            mask[r, c] = True
    return depth, flow, mask, landed


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_renderer_matches_brute_force_near_the_camera(dtype):
    H, W, N = 30, 52, 4000  # a small image: heavy collisions, many points near the borders
    K = torch.tensor([[40.0, 0.0, 25.3], [0.0, 40.0, 14.6], [0.0, 0.0, 1.0]], dtype=torch.float64)
    pts = _street_points(N, seed=11).expand(2, -1, -1).clone()
    pts[1] = _street_points(N, seed=12)
    # points just in front of the camera under T_init that are behind it under T_gt
    T_gt = AXES.expand(2, 4, 4).clone()
    T_init = T_gt.clone()
    T_init[:, 2, 3] += 0.4  # camera z: a point at z_gt in (-0.3, 0.1) has z_init in (0.1, 0.5)
    T_init = T_init @ inverse_transform(sample_perturbation(2, generator=torch.Generator().manual_seed(13)))
    near = torch.tensor([[0.1, 0.0, 0.0], [0.2, 0.05, 0.0], [0.05, -0.03, 0.01]], dtype=torch.float64)
    pts[:, :3] = near + torch.tensor([0.27, 0.0, -0.08], dtype=torch.float64)  # ~0.1 m ahead under T_gt
    point_mask = torch.rand(2, N, generator=torch.Generator().manual_seed(14)) > 0.1
    out = render_calibration_targets(
        pts.to(dtype), K.expand(2, 3, 3).to(dtype), T_gt.to(dtype), T_init.to(dtype), H, W,
        point_mask=point_mask,
    )  # fmt: skip
    assert (
        out.depth.shape == (2, 1, H, W) and out.flow.shape == (2, 2, H, W) and out.mask.shape == (2, 1, H, W)
    )
    owned_without_flow = collisions = 0
    for b in range(2):
        ref_depth, ref_flow, ref_mask, landed = _brute_force_depth_and_flow(
            pts[b].to(dtype).double().numpy(), K.numpy(), T_gt[b].to(dtype).double().numpy(),
            T_init[b].to(dtype).double().numpy(), H, W, point_mask[b].numpy(),
        )  # fmt: skip
        np.testing.assert_array_equal(out.depth[b, 0].numpy() > 0, ref_depth > 0)
        np.testing.assert_array_equal(out.mask[b, 0].numpy(), ref_mask)
        tol = 1e-9 if dtype == torch.float64 else 2e-3
        np.testing.assert_allclose(out.depth[b, 0].numpy(), ref_depth, rtol=tol, atol=0)
        np.testing.assert_allclose(out.flow[b].numpy(), ref_flow, rtol=0, atol=tol * 50)
        owned_without_flow += int(((ref_depth > 0) & ~ref_mask).sum())
        collisions += landed - int((ref_depth > 0).sum())
    assert owned_without_flow > 0  # the T_gt-behind-camera case really happened
    assert collisions > int((out.depth > 0).sum())  # more points lost a z-buffer test than won one
