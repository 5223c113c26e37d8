"""Per-axis perturbation ranges and the residual share of training samples (data.residual_*)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import CalibrationDataset
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import axis_ranges, matrix_to_euler, sample_perturbation, scale_unit_parameters


def _parameters(dT: torch.Tensor) -> np.ndarray:
    """``(n, 6)`` ``[t (m), roll, pitch, yaw (deg)]`` read back from ``(n, 4, 4)`` perturbations."""
    euler = torch.rad2deg(matrix_to_euler(dT[:, :3, :3]))
    return torch.cat([dT[:, :3, 3], euler], 1).numpy()


def test_a_number_means_the_same_range_on_every_axis():
    assert axis_ranges(0.1, "x") == (0.1, 0.1, 0.1)
    assert axis_ranges([0, 0.05, 2], "x") == (0.0, 0.05, 2.0)
    unit = torch.ones(1, 6)
    np.testing.assert_allclose(scale_unit_parameters(unit, 0.1, 5.0)[0], [0.1] * 3 + [5.0] * 3)
    np.testing.assert_allclose(scale_unit_parameters(-unit, [0, 0.02, 0.1], [1, 2, 3])[0], [0, -0.02, -0.1, -1, -2, -3])


@pytest.mark.parametrize("bad", [-0.1, [0.1, 0.1], [0.1, -1, 0.1], float("nan"), "wide", [0.1, float("inf"), 0]])
def test_bad_ranges_name_the_option(bad):
    with pytest.raises(ValueError, match="max_translation"):
        scale_unit_parameters(torch.zeros(1, 6), bad, 5.0)


def test_sampled_perturbations_respect_each_axis_range():
    """Many draws: every axis stays inside its own half-range and reaches near its edge."""
    t_range, r_range = (0.0, 0.03, 0.10), (0.5, 2.0, 5.0)
    params = _parameters(sample_perturbation(4000, t_range, r_range, generator=torch.Generator().manual_seed(0)))
    bounds = np.array(t_range + r_range)
    extent = np.abs(params).max(0)
    assert np.all(extent <= bounds + 1e-9)
    assert np.all(extent >= 0.97 * bounds)  # uniform: the largest of 4000 draws is near the edge


class _Frames:
    """Synthetic-free source: points on a wall 10 m ahead of a KITTI-like camera."""

    frame_ids = ["wall/0"]

    def __len__(self):
        return 1

    def __getitem__(self, i):
        from dxq_lightning.data.frame import Frame

        rng = np.random.default_rng(0)
        pts = np.stack([np.full(4000, 10.0), rng.uniform(-8, 8, 4000), rng.uniform(-2, 2, 4000), np.ones(4000)], 1)
        K = np.array([[240.0, 0, 208], [0, 240.0, 64], [0, 0, 1]])
        T = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.0], [1, 0, 0, 0.0], [0, 0, 0, 1]])
        return Frame(np.zeros((128, 416, 3), np.uint8), pts.astype(np.float32), K, T, "wall/0", "image_2")


def _training_draws(n: int, **kwargs) -> np.ndarray:
    ds = CalibrationDataset(_Frames(), image_size=(128, 416), split="train", **kwargs)
    torch.manual_seed(0)
    return _parameters(torch.stack([ds[0]["dT"] for _ in range(n)]).double())


def test_per_axis_ranges_reach_the_training_samples():
    """A translation known from CAD: ``max_translation: [0, 0, 0]`` leaves it untouched."""
    params = _training_draws(200, max_translation=[0, 0, 0], max_rotation_deg=[0, 0, 3.0])
    assert np.abs(params[:, :5]).max() < 1e-9  # only yaw is perturbed
    assert 2.5 < np.abs(params[:, 5]).max() <= 3.0 + 1e-9


def test_the_residual_share_draws_from_the_narrow_range():
    wide, narrow = 5.0, 0.5
    params = _training_draws(
        400, max_rotation_deg=wide, residual_fraction=0.5, residual_max_rotation_deg=narrow
    )
    in_narrow = np.abs(params[:, 3:]).max(1) <= narrow + 1e-9
    # A wide draw has all three angles within 0.5 deg with probability (0.1)^3: the narrow
    # samples are the residual share. Binomial(400, 0.5) lies in [160, 240] with overwhelming odds.
    assert 160 <= in_narrow.sum() <= 240
    assert np.abs(params[:, :3]).max() > 0.09  # translation keeps its (default) full range
    everything = _training_draws(50, residual_fraction=1.0, residual_max_rotation_deg=narrow)
    assert np.abs(everything[:, 3:]).max() <= narrow + 1e-9


def test_the_residual_share_is_training_only_and_checked():
    cfg = SourceConfig(kind="synthetic", num_frames=2, seed=3, render_size=[64, 208], scan="fov")
    dm = DXQDataModule(
        train=cfg, test=cfg, image_size=(64, 208), residual_fraction=1.0, residual_max_rotation_deg=0.1,
        max_translation=[0.1, 0.0, 0.0],
    )
    assert dm.max_translation == (0.1, 0.0, 0.0)
    dm.setup("fit")
    dm.setup("test")
    assert dm.datasets["train"].residual_fraction == 1.0
    assert dm.datasets["test"].residual_fraction == 0.0  # fixed test perturbations stay the full range
    assert dm.datasets["test"].max_translation == (0.1, 0.0, 0.0)
    with pytest.raises(ValueError, match="data.residual_fraction"):
        DXQDataModule(train=cfg, residual_fraction=1.5)
    with pytest.raises(ValueError, match="data.max_rotation_deg"):
        DXQDataModule(train=cfg, max_rotation_deg=[1, 2])
    with pytest.raises(ValueError, match="data.residual_max_translation"):
        DXQDataModule(train=cfg, residual_max_translation=-1)
    assert math.isclose(dm.datasets["train"].residual_max_rotation_deg[2], 0.1)
