"""``model.pose_huber_delta``: the pose layer's Huber kernel, set from a checkpoint's hyper-parameters.

Reference: an oracle network that returns the true flow of the rendered scene, with a gross error
(+25 px in both components) on one point in ten. Least squares follows the corrupted points; the
Huber kernel leaves the pose close to the truth. The kernel itself is checked against a plain
least-squares fit in tests/test_model_gauss_newton.py.
"""

from __future__ import annotations

import math

import pytest
import torch

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error
from dxq_lightning.model import DXQCalibrator
from dxq_lightning.training.module import DXQNetModule
from oracle_render import render_the_truth_into
from stand_in_nets import stand_in_output

SIZE = (64, 208)


@pytest.fixture(scope="module")
def batch():
    frames = SyntheticScenes(2, seed=23, image_size=SIZE, scan="fov")
    ds = CalibrationDataset(frames, image_size=SIZE, split="test", seed=9, max_points=4000)
    return collate_calibration([ds[0], ds[1]])


class CorruptedOracle(torch.nn.Module):
    """The true flow of the last rendered targets, 25 px off on a fixed tenth of the pixels."""

    def __init__(self):
        super().__init__()
        self.targets = None

    def forward(self, image, depth, iterations=None, return_features=False, rgb_features=None):
        flow = self.targets.flow.clone()
        gross = torch.rand(flow[:, :1].shape, generator=torch.Generator().manual_seed(4)) < 0.1
        flow = flow + 25.0 * gross
        return stand_in_output([flow], [torch.ones_like(flow)], image, depth, return_features)


def _calibrate(batch, monkeypatch, huber_delta):
    hparams = {"size": "small", "iterations": 1, "pose_prior_strength": 0.0, "pose_huber_delta": huber_delta}
    calibrator = DXQCalibrator.from_hparams(hparams)
    assert calibrator.pose_layer.huber_delta == huber_delta
    oracle = calibrator.net = CorruptedOracle()
    render_the_truth_into(oracle, batch["T_gt"], monkeypatch)
    result = calibrator(batch["image"], batch["points"], batch["K"], batch["T_init"], batch["point_mask"])
    return calibration_error(result.T_pred.double(), batch["T_gt"].double())


def test_the_huber_kernel_resists_gross_flow_errors(batch, monkeypatch):
    start = calibration_error(batch["T_init"].double(), batch["T_gt"].double())
    plain = _calibrate(batch, monkeypatch, None)
    robust = _calibrate(batch, monkeypatch, 2.0)
    assert start["E_r"].min() > 1.0
    assert plain["E_t"].min() > 2.0, plain  # least squares is dragged by a tenth of the points (cm)
    assert torch.all(robust["E_t"] < 0.25 * plain["E_t"]), (robust, plain)
    assert torch.all(robust["E_r"] < 0.25 * plain["E_r"]), (robust, plain)


def test_the_module_passes_it_to_the_pose_layer_and_rejects_bad_values():
    assert DXQNetModule.from_hparams(dict(size="small")).pose_layer.huber_delta is None
    assert DXQNetModule.from_hparams(dict(size="small", pose_huber_delta=2.0)).pose_layer.huber_delta == 2.0
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="huber_delta must be > 0"):
            DXQNetModule.from_hparams(dict(size="small", pose_huber_delta=bad))
