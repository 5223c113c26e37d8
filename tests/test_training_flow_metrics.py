"""Per-axis flow diagnostics against numpy (Pearson, MAE) and a per-cell loop (soft-argmax)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dxq_lightning.training.flow_metrics import FlowAxisMetrics, cell_mean_flow, correlation_peak_flow


def test_flow_axis_metrics_match_numpy_over_several_updates():
    g = torch.Generator().manual_seed(0)
    target = torch.randn(300, 2, generator=g, dtype=torch.float64) * torch.tensor([12.0, 8.0], dtype=torch.float64)
    # u carries half of the target plus noise, v almost all of it
    pred = torch.stack(
        (0.5 * target[:, 0] + torch.randn(300, generator=g, dtype=torch.float64) * 6, target[:, 1] + 0.3), dim=1
    )
    metric = FlowAxisMetrics()
    for chunk in (slice(0, 7), slice(7, 150), slice(150, 300)):
        metric.update(pred[chunk].float(), target[chunk].float())
    out = metric.compute()
    p, t = pred.float().double().numpy(), target.float().double().numpy()
    for i, axis in enumerate(("u", "v")):
        assert out[f"{axis}_err"].item() == pytest.approx(np.abs(p[:, i] - t[:, i]).mean(), rel=1e-9)
        assert out[f"{axis}_corr"].item() == pytest.approx(np.corrcoef(p[:, i], t[:, i])[0, 1], abs=1e-9)
    assert int(out["n"]) == 300
    # u: cov 0.5 * 12^2 over sqrt(12^2 * (6^2 + 6^2)) * 12 = 0.71
    assert out["v_corr"] > 0.99 and 0.6 < out["u_corr"] < 0.8


def test_flow_axis_metrics_constant_prediction_has_no_correlation_and_bad_rows_are_dropped():
    metric = FlowAxisMetrics()
    target = torch.tensor([[1.0, 2.0], [3.0, -1.0], [float("nan"), 0.0], [-2.0, 5.0]])
    metric.update(torch.zeros(4, 2), target)
    out = metric.compute()
    assert math.isnan(out["u_corr"].item()) and math.isnan(out["v_corr"].item())
    assert out["u_err"].item() == pytest.approx((1 + 3 + 2) / 3)
    assert int(out["n"]) == 3
    empty = FlowAxisMetrics().compute()
    assert math.isnan(empty["u_err"].item())
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        metric.update(torch.zeros(4, 3), torch.zeros(4, 3))


def _peak_loop(f_depth: np.ndarray, f_rgb: np.ndarray, radius: int) -> np.ndarray:
    B, C, h, w = f_depth.shape
    out = np.zeros((B, 2, h, w))
    for b in range(B):
        for y in range(h):
            for x in range(w):
                logits, offsets = [], []
                for dy in range(-radius, radius + 1):
                    for dx in range(-radius, radius + 1):
                        yy, xx = y + dy, x + dx
                        if 0 <= yy < h and 0 <= xx < w:
                            logits.append(f_depth[b, :, y, x] @ f_rgb[b, :, yy, xx] / math.sqrt(C))
                            offsets.append((dx, dy))
                p = np.exp(np.array(logits) - max(logits))
                p /= p.sum()
                out[b, :, y, x] = (p[:, None] * np.array(offsets)).sum(0)
    return out


def test_correlation_peak_flow_matches_a_per_cell_loop_and_finds_a_known_shift():
    g = torch.Generator().manual_seed(1)
    f_depth = torch.randn(2, 5, 6, 7, generator=g, dtype=torch.float64)
    f_rgb = torch.randn(2, 5, 6, 7, generator=g, dtype=torch.float64)
    got = correlation_peak_flow(f_depth, f_rgb, radius=2).numpy()
    np.testing.assert_allclose(got, _peak_loop(f_depth.numpy(), f_rgb.numpy(), 2), atol=1e-12)

    # sharp features shifted by (+2, -1) cells: the peak sits at that offset
    feats = torch.randn(1, 32, 10, 12, generator=g, dtype=torch.float64) * 10
    shifted = torch.roll(feats, shifts=(-1, 2), dims=(2, 3))
    peak = correlation_peak_flow(feats, shifted, radius=3)
    inner = peak[0, :, 2:-2, 3:-3]
    assert torch.allclose(inner[0], torch.full_like(inner[0], 2.0), atol=1e-6)
    assert torch.allclose(inner[1], torch.full_like(inner[1], -1.0), atol=1e-6)


def test_cell_mean_flow_averages_only_pixels_with_flow():
    flow = torch.zeros(1, 2, 4, 4)
    mask = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    flow[0, :, 0, 0], mask[0, 0, 0, 0] = torch.tensor([2.0, 4.0]), True
    flow[0, :, 1, 1], mask[0, 0, 1, 1] = torch.tensor([4.0, -2.0]), True
    flow[0, :, 2, 3] = 99.0  # no mask: ignored
    cell, has = cell_mean_flow(flow, mask, stride=2)
    assert has[0, 0].tolist() == [[True, False], [False, False]]
    assert cell[0, :, 0, 0].tolist() == [3.0, 1.0]
    assert cell[0, :, 1, 1].tolist() == [0.0, 0.0]
