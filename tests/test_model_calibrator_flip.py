"""``flip_averaging``: the network also sees the left-right mirrored inputs; the two flows are fused.

Reference: the mirrored scene built from geometry, independently of the image flip -- the camera's
x axis negated (``diag(-1, 1, 1)`` applied to the extrinsic) and the principal point moved to
``W - 1 - c_x``. Its rendered depth image is the flipped depth image, and its true flow is what a
perfect network returns for the mirrored inputs. An oracle network returning the true flow of
whichever scene it is shown must stay exact with flip averaging, and a constant horizontal bias
(a network that sees every scene shifted by ``b`` pixels to the right) must cancel.
"""

from __future__ import annotations

import pytest
import torch

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error, render_calibration_targets
from dxq_lightning.model import (
    CalibratorSettings,
    DXQCalibrator,
    GaussNewtonPose,
    fuse_flows,
    mirrored_flow,
)
from dxq_lightning.training.module import DXQNetModule
from stand_in_nets import stand_in_output

SIZE = (64, 208)
MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


@pytest.fixture(scope="module")
def batch():
    frames = SyntheticScenes(2, seed=17, image_size=SIZE, scan="fov")
    ds = CalibrationDataset(frames, image_size=SIZE, split="test", seed=5, max_points=4000)
    return collate_calibration([ds[0], ds[1]])


def _targets(batch, T_init, mirrored: bool):
    """The true targets of the scene (``T_gt`` against ``T_init``), or of its mirror image."""
    K, T_gt, T_init = batch["K"].float(), batch["T_gt"].float(), T_init.float()
    if mirrored:
        K = K.clone()
        K[:, 0, 2] = (SIZE[1] - 1) - K[:, 0, 2]
        T_gt, T_init = MIRROR @ T_gt, MIRROR @ T_init
    points, mask = batch["points"].float(), batch["point_mask"]
    return render_calibration_targets(points, K, T_gt, T_init, *SIZE, point_mask=mask)


def test_a_mirrored_scene_renders_the_flipped_depth_and_the_mirrored_flow(batch):
    plain = _targets(batch, batch["T_init"], mirrored=False)
    mirror = _targets(batch, batch["T_init"], mirrored=True)
    assert torch.equal(mirror.depth, plain.depth.flip(-1))
    both = (mirror.mask.bool() & plain.mask.flip(-1).bool()).expand(-1, 2, -1, -1)
    assert both.sum() > 500 and plain.flow.abs().max() > 5  # a real, non-trivial flow
    assert torch.allclose(mirrored_flow(plain.flow)[both], mirror.flow[both], atol=1e-3)
    assert torch.equal(mirrored_flow(mirrored_flow(plain.flow)), plain.flow)


class MirrorAwareOracle(torch.nn.Module):
    """The true flow of the scene it is shown (the original or its mirror), plus ``bias`` in u."""

    def __init__(self, batch, bias: float = 0.0):
        super().__init__()
        self.batch, self.bias, self.T_init, self.seen = batch, bias, None, []

    def forward(self, image, depth, iterations=None, return_features=False, rgb_features=None):
        plain = _targets(self.batch, self.T_init, mirrored=False)
        mirror = _targets(self.batch, self.T_init, mirrored=True)
        if torch.equal(depth, plain.depth):
            truth, self.seen = plain, self.seen + ["plain"]
        else:
            assert torch.equal(depth, mirror.depth) and torch.equal(image, self.batch["image"].flip(-1))
            truth, self.seen = mirror, self.seen + ["mirror"]
        flow = truth.flow.clone()
        flow[:, 0] += self.bias
        return stand_in_output([flow], [torch.ones_like(flow)], image, depth, return_features)


def _calibrate(batch, monkeypatch, bias: float, flip: bool, rounds: int = 1):
    oracle = MirrorAwareOracle(batch, bias)
    original_render = DXQCalibrator.render

    def render_and_remember(points, K, T_init, image_size, point_mask=None, intensity=None):
        oracle.T_init = T_init  # the oracle's truth is that of the start the calibrator renders
        return original_render(points, K, T_init, image_size, point_mask, intensity)

    monkeypatch.setattr(DXQCalibrator, "render", staticmethod(render_and_remember))
    calibrator = DXQCalibrator(
        oracle, GaussNewtonPose(prior_strength=0.0), flip_averaging=flip, refinement_rounds=rounds
    )
    result = calibrator(batch["image"], batch["points"], batch["K"], batch["T_init"], batch["point_mask"])
    assert oracle.seen == (["plain", "mirror"] if flip else ["plain"]) * rounds
    return calibration_error(result.T_pred.double(), batch["T_gt"].double())


def test_flip_averaging_keeps_an_exact_flow_exact(batch, monkeypatch):
    for rounds in (1, 2):
        err = _calibrate(batch, monkeypatch, bias=0.0, flip=True, rounds=rounds)
        assert err["E_r"].max() < 1e-3 and err["E_t"].max() < 1e-2, err


def test_flip_averaging_cancels_a_constant_horizontal_bias(batch, monkeypatch):
    start = calibration_error(batch["T_init"].double(), batch["T_gt"].double())
    biased = _calibrate(batch, monkeypatch, bias=3.0, flip=False)
    averaged = _calibrate(batch, monkeypatch, bias=3.0, flip=True)
    # 3 px to the right reads as a yaw turn of about 3 / f rad: well above the exact solution
    assert start["E_r"].min() > 1.0 and biased["E_r"].min() > 0.5, biased
    assert averaged["E_r"].max() < 1e-3 and averaged["E_t"].max() < 1e-2, averaged


def test_the_setting_travels_from_the_module_hyperparameters():
    assert CalibratorSettings().flip_averaging is False
    assert CalibratorSettings.from_hparams({"flip_averaging": 1}).flip_averaging is True
    module = DXQNetModule.from_hparams(dict(size="small", flip_averaging=True))
    assert module.calibrator.settings.flip_averaging is True
    assert DXQNetModule.from_hparams(dict(size="small")).calibrator.settings.flip_averaging is False


def test_fuse_flows_is_the_inverse_variance_estimate():
    a, b = torch.zeros(1, 2, 2, 3, dtype=torch.float64), torch.full((1, 2, 2, 3), 3.0, dtype=torch.float64)
    one, two = torch.ones_like(a), torch.full_like(a, 2.0)
    flow, sigma = fuse_flows(a, one, b, two)  # weights 1 and 1/4: (0 + 3/4) / (5/4)
    assert torch.allclose(flow, torch.full_like(a, 0.6))
    assert torch.allclose(sigma, torch.full_like(a, 1.25**-0.5))
    flow, sigma = fuse_flows(a, two, b, two)  # equal sigmas: the mean, sigma / sqrt(2)
    assert torch.allclose(flow, torch.full_like(a, 1.5)) and torch.allclose(sigma, torch.full_like(a, 2**0.5))
