"""render_calibration_targets (the training renderer) against a per-point brute-force loop."""

from __future__ import annotations

import math

import torch

from dxq_lightning.geometry import inverse_transform, render_calibration_targets, sample_perturbation
from dxq_lightning.geometry.projection import MIN_DEPTH

H, W = 24, 40
K = torch.tensor([[30.0, 0.0, 19.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _scene(batch: int, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    # A crowd in front of a small camera (many points per pixel), some behind it, some off-image,
    # and exact duplicates (ties must go to the lowest index).
    points = torch.randn(batch, n, 3, generator=g, dtype=torch.float64) * torch.tensor([3.0, 2.0, 4.0])
    points[..., 2] += 4.0
    points[:, n // 2 : n // 2 + 20] = points[:, :20]
    T_gt = torch.eye(4, dtype=torch.float64).expand(batch, 4, 4).clone()
    T_init = T_gt @ inverse_transform(sample_perturbation(batch, 0.3, 10.0, generator=g))
    mask = torch.rand(batch, n, generator=g) > 0.1
    return points, K.expand(batch, 3, 3).clone(), T_gt, T_init, mask


def _brute_force(points, T_gt, T_init, point_mask):
    B, N = points.shape[:2]
    depth = torch.zeros(B, 1, H, W, dtype=torch.float64)
    flow = torch.zeros(B, 2, H, W, dtype=torch.float64)
    mask = torch.zeros(B, 1, H, W, dtype=torch.bool)
    winner = torch.full((B, H, W), -1, dtype=torch.long)
    pixel = torch.zeros(B, N, dtype=torch.long)
    visible = torch.zeros(B, N, dtype=torch.bool)
    uv = {}
    for b in range(B):
        for n in range(N):
            p = points[b, n].tolist()
            for name, T in (("init", T_init[b]), ("gt", T_gt[b])):
                x, y, z = (sum(T[r, c].item() * p[c] for c in range(3)) + T[r, 3].item() for r in range(3))
                u, v = K[0, 0].item() * x / z + K[0, 2].item(), K[1, 1].item() * y / z + K[1, 2].item()
                uv[name, b, n] = (u, v, z)
            u, v, z = uv["init", b, n]
            if not point_mask[b, n] or z <= MIN_DEPTH:
                continue
            col, row = math.floor(u + 0.5), math.floor(v + 0.5)
            if not (0 <= col < W and 0 <= row < H):
                continue
            pixel[b, n] = row * W + col
            if 1.0 / z > depth[b, 0, row, col]:  # strictly nearer: ties keep the lower index
                depth[b, 0, row, col], winner[b, row, col] = 1.0 / z, n
        for row in range(H):
            for col in range(W):
                n = int(winner[b, row, col])
                if n < 0 or uv["gt", b, n][2] <= MIN_DEPTH:
                    continue
                visible[b, n], mask[b, 0, row, col] = True, True
                flow[b, :, row, col] = torch.tensor(uv["gt", b, n][:2], dtype=torch.float64) - torch.tensor(
                    uv["init", b, n][:2], dtype=torch.float64
                )
    return depth, flow, mask, winner, pixel, visible, uv


def test_training_renderer_matches_a_per_point_loop():
    points, K_b, T_gt, T_init, point_mask = _scene(2, 300, seed=5)
    t = render_calibration_targets(points, K_b, T_gt, T_init, H, W, point_mask=point_mask)
    depth, flow, mask, winner, pixel, visible, uv = _brute_force(points, T_gt, T_init, point_mask)
    assert (winner >= 0).sum() > 150 and visible.any() and (~visible & point_mask).any()
    assert torch.equal(t.winner, winner) and torch.equal(t.mask, mask)
    assert torch.equal(t.pixel, pixel) and torch.equal(t.visible, visible)
    torch.testing.assert_close(t.depth, depth, rtol=1e-12, atol=0)
    torch.testing.assert_close(t.flow, flow, rtol=0, atol=1e-9)
    assert t.flow.is_contiguous() and t.flow.shape == (2, 2, H, W)
    for name, out in (("init", t.uv_init), ("gt", t.uv_gt)):
        for b in range(2):
            for n in range(300):
                u, v, z = uv[name, b, n]
                if z > MIN_DEPTH:
                    torch.testing.assert_close(out[b, n], torch.tensor([u, v], dtype=torch.float64), rtol=1e-10, atol=1e-9)
    assert torch.isfinite(t.uv_init).all() and torch.isfinite(t.uv_gt).all()


def test_single_scan_float32_equals_the_batched_float64_winners():
    """The B == 1 shortcut and the float32 packed z-buffer pick the same owners as float64."""
    points, K_b, T_gt, T_init, point_mask = _scene(2, 300, seed=9)
    t64 = render_calibration_targets(points, K_b, T_gt, T_init, H, W, point_mask=point_mask)
    for b in range(2):
        one = [x[b : b + 1] for x in (points, K_b, T_gt, T_init)]
        t32 = render_calibration_targets(*(x.float() for x in one), H, W, point_mask=point_mask[b : b + 1])
        agree = (t32.winner == t64.winner[b : b + 1]).float().mean()
        assert agree > 0.97  # float32 rounding may move a point across a pixel border
        same = t32.winner == t64.winner[b : b + 1]
        torch.testing.assert_close(t32.depth[0, 0][same[0]].double(), t64.depth[b, 0][same[0]], rtol=1e-6, atol=0)


def test_float32_flow_image_is_clean_after_serving_as_the_zbuffer_scratch():
    """In float32 the zeroed flow image is the z-buffer's int64 scratch: afterwards it holds the
    flow at owned pixels and exact zeros everywhere else, like the float64 path's fresh image."""
    points, K_b, T_gt, T_init, point_mask = _scene(2, 300, seed=11)
    t64 = render_calibration_targets(points, K_b, T_gt, T_init, H, W, point_mask=point_mask)
    t32 = render_calibration_targets(*(x.float() for x in (points, K_b, T_gt, T_init)), H, W, point_mask=point_mask)
    assert torch.equal(t32.flow * ~t32.mask, torch.zeros_like(t32.flow))  # no packed key left behind
    same = (t32.winner == t64.winner) & t32.mask[:, 0] & t64.mask[:, 0]
    assert same.sum() > 0.9 * t64.mask.sum() and torch.isfinite(t32.flow).all()
    for c in range(2):
        torch.testing.assert_close(t32.flow[:, c][same].double(), t64.flow[:, c][same], rtol=0, atol=1e-3)
    # the per-point rows: (B, N, 2) views with the values of a fresh projection
    assert t32.uv_init.shape == (2, 300, 2) and t32.owner_key.shape == t32.owner_point.shape
    torch.testing.assert_close(t32.uv_gt.double(), t64.uv_gt, rtol=1e-5, atol=1e-3)


def test_under_mixed_precision_autocast_the_renderer_stays_exact():
    """A validation or calibration round under ``--trainer.precision bf16-mixed`` re-renders inside
    autocast: the renderer must not let it turn its projections into bfloat16 (pixels off by
    several columns, or off the image). Same results as outside autocast, to the bit."""
    points, K_b, T_gt, T_init, point_mask = _scene(2, 300, seed=12)
    inputs = [x.float() for x in (points, K_b, T_gt, T_init)]
    inputs[0] = inputs[0] * 10  # a wider scene at a larger camera, where bfloat16 columns are coarse
    inputs[1] = inputs[1] * torch.tensor([[20.0], [20.0], [1.0]])
    plain_t = render_calibration_targets(*inputs, 480, 800, point_mask=point_mask)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        auto_t = render_calibration_targets(*inputs, 480, 800, point_mask=point_mask)
    assert plain_t.mask.sum() > 100
    for a, b in ((plain_t.depth, auto_t.depth), (plain_t.flow, auto_t.flow), (plain_t.uv_gt, auto_t.uv_gt)):
        assert a.dtype == b.dtype == torch.float32 and torch.equal(a, b)
