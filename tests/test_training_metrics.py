"""Calibration and uncertainty metrics against numpy / scipy on the same data."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
import torch

from dxq_lightning.geometry import (
    ERROR_KEYS,
    calibration_error,
    inverse_transform,
    sample_perturbation,
    se3_exp,
)
from dxq_lightning.training.metrics import (
    TABLE_KEYS,
    CalibrationMetrics,
    UncertaintyErrorCorrelation,
    format_table,
    median,
)

F64 = torch.float64


def poses(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    T_gt = se3_exp((torch.rand(n, 6, generator=g, dtype=F64) - 0.5) * 2)
    T_pred = T_gt @ inverse_transform(sample_perturbation(n, 0.02, 0.5, generator=g))
    return T_pred, T_gt


def test_calibration_metrics_match_numpy_over_several_updates():
    T_pred, T_gt = poses(11, seed=1)  # odd total, even first chunk
    metric = CalibrationMetrics()
    for chunk in (slice(0, 4), slice(4, 5), slice(5, 11)):
        metric.update(T_pred[chunk], T_gt[chunk])
    result = metric.compute()
    reference = {k: v.numpy() for k, v in calibration_error(T_pred, T_gt).items()}
    assert set(result) == {f"{k}_{s}" for k in ERROR_KEYS for s in ("mean", "median", "std")}
    assert all("/" not in name for name in result)
    for key, values in reference.items():
        assert result[f"{key}_mean"].item() == pytest.approx(np.mean(values), rel=1e-12)
        assert result[f"{key}_median"].item() == pytest.approx(np.median(values), rel=1e-12)
        assert result[f"{key}_std"].item() == pytest.approx(np.std(values), rel=1e-12)
    frames = metric.per_frame()
    np.testing.assert_allclose(frames["E_t"].numpy(), reference["E_t"], rtol=1e-12)


def test_median_is_the_true_median():
    values = torch.tensor([4.0, 1.0, 3.0, 2.0])
    assert median(values).item() == 2.5  # torch.median would give 2
    assert median(torch.tensor([5.0, 1.0, 3.0])).item() == 3.0
    assert torch.isnan(median(torch.tensor([])))


def test_merged_halves_equal_one_metric_like_ddp():
    T_pred, T_gt = poses(10, seed=2)
    whole, first, second = CalibrationMetrics(), CalibrationMetrics(), CalibrationMetrics()
    whole.update(T_pred, T_gt)
    first.update(T_pred[:6], T_gt[:6])
    second.update(T_pred[6:], T_gt[6:])
    first.merge_state(second)
    merged, expected = first.compute(), whole.compute()
    for name, value in expected.items():
        assert merged[name].item() == pytest.approx(value.item(), rel=1e-12)
    # After reset, nothing is left; empty gives NaN rather than an error.
    whole.reset()
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert torch.isnan(whole.compute()["E_t_mean"])


def test_format_table_holds_the_numbers():
    T_pred, T_gt = poses(7, seed=3)
    calibrated = CalibrationMetrics()
    calibrated.update(T_pred, T_gt)
    initial = CalibrationMetrics()
    initial.update(
        T_gt @ inverse_transform(sample_perturbation(7, generator=torch.Generator().manual_seed(4))), T_gt
    )
    results = {"initial": initial.compute(), "calibrated": calibrated.compute()}
    table = format_table(results)
    lines = table.splitlines()
    assert len(lines) == 2 + 6
    assert "E_t (cm)" in lines[0] and "E_yaw (deg)" in lines[0]
    mean_row = [c.strip() for c in lines[5].strip("|").split("|")]
    assert mean_row[:2] == ["calibrated", "Mean"]
    assert mean_row[2:] == [f"{results['calibrated'][f'{k}_mean'].item():.3f}" for k in TABLE_KEYS]
    std_row = [c.strip() for c in lines[4].strip("|").split("|")]
    assert std_row[:2] == ["", "Std"]
    assert std_row[6] == f"{results['initial']['E_r_std'].item():.3f}"
    with pytest.raises(KeyError, match="E_t_mean"):
        format_table({"bad": {}})


def test_uncertainty_correlation_matches_scipy():
    g = torch.Generator().manual_seed(5)
    u = torch.rand(3000, generator=g, dtype=F64)
    e = 2.0 * u + 0.3 + torch.randn(3000, generator=g, dtype=F64) * 0.4
    e[:10] = 0.25  # a few ties for the rank correlation
    metric = UncertaintyErrorCorrelation(max_points_per_update=5000)
    metric.update(u[:1000], e[:1000])
    metric.update(u[1000:], e[1000:])
    out = metric.compute()
    u32, e32 = u.float().double().numpy(), e.float().double().numpy()  # states are float32
    ref = scipy.stats.linregress(u32, e32)
    assert out["slope"].item() == pytest.approx(ref.slope, rel=1e-9)
    assert out["intercept"].item() == pytest.approx(ref.intercept, rel=1e-9)
    assert out["r2"].item() == pytest.approx(ref.rvalue**2, rel=1e-9)
    assert out["p_value"].item() == pytest.approx(ref.pvalue, rel=1e-6, abs=1e-300)
    assert out["spearman"].item() == pytest.approx(scipy.stats.spearmanr(u32, e32).statistic, rel=1e-9)
    assert out["n"].item() == 3000
    # Decile means: the same fit on ten points.
    order = np.argsort(u32, kind="stable")
    centres = [c.mean() for c in np.array_split(u32[order], 10)]
    means = [c.mean() for c in np.array_split(e32[order], 10)]
    assert out["r2_binned"].item() == pytest.approx(
        scipy.stats.linregress(centres, means).rvalue ** 2, rel=1e-9
    )
    c, m = metric.binned(10)
    np.testing.assert_allclose(c.numpy(), centres, rtol=1e-9)
    np.testing.assert_allclose(m.numpy(), means, rtol=1e-9)


def test_uncertainty_correlation_limits():
    u = torch.linspace(0, 1, 500, dtype=F64)
    metric = UncertaintyErrorCorrelation()
    metric.update(u, 3.0 * u + 1.0)
    out = metric.compute()
    assert out["r2"].item() == pytest.approx(1.0, abs=1e-6)
    assert out["spearman"].item() == pytest.approx(1.0)
    assert out["p_value"].item() < 1e-100
    g = torch.Generator().manual_seed(6)
    independent = UncertaintyErrorCorrelation()
    independent.update(torch.rand(2000, generator=g), torch.rand(2000, generator=g))
    assert independent.compute()["p_value"].item() > 0.01


def test_uncertainty_subsampling_is_bounded_and_reproducible():
    g = torch.Generator().manual_seed(7)
    u, e = torch.rand(10_000, generator=g), torch.rand(10_000, generator=g)
    u[5] = float("nan")
    a, b = (
        UncertaintyErrorCorrelation(max_points_per_update=300),
        UncertaintyErrorCorrelation(max_points_per_update=300),
    )
    for metric in (a, b):
        metric.update(u, e)
        metric.update(u, e)
    assert a.compute()["n"].item() == 600
    torch.testing.assert_close(a.compute()["slope"], b.compute()["slope"])
    assert torch.isfinite(a.compute()["slope"])
    # Different calls draw different subsets.
    assert not torch.equal(a.uncertainty[0], a.uncertainty[1])
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert torch.isnan(UncertaintyErrorCorrelation().compute()["r2"])
    # DDP-like: two halves merged equal one metric on all pairs (no subsampling here).
    halves = [UncertaintyErrorCorrelation(max_points_per_update=20_000) for _ in range(3)]
    halves[0].update(u[:4000], e[:4000])
    halves[1].update(u[4000:], e[4000:])
    halves[2].update(u, e)
    halves[0].merge_state(halves[1])
    merged, whole = halves[0].compute(), halves[2].compute()
    for key in ("slope", "intercept", "r2", "spearman", "n"):
        torch.testing.assert_close(merged[key], whole[key])
