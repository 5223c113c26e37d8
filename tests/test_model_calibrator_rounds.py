"""``model.refinement_rounds``: round k re-renders through round k-1's estimate and solves again.

Reference: an oracle network that returns a known fraction of the true flow of whatever depth
image it is given. With the whole flow the first round is exact and later rounds keep it; with
half of it every round halves the remaining error (the flow-to-pose map is close to linear at
these angles), so two rounds leave about a quarter.
"""

from __future__ import annotations

import pytest
import torch

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error
from dxq_lightning.model import DXQCalibrator, GaussNewtonPose
from dxq_lightning.training.module import DXQNetModule
from oracle_render import render_the_truth_into
from stand_in_nets import stand_in_output


class OracleNet(torch.nn.Module):
    """``scale`` times the true flow of the last rendered targets; sigma 1 everywhere."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale, self.targets, self.calls = scale, None, 0

    def forward(self, image, depth, iterations=None, return_features=False, rgb_features=None):
        self.calls += 1
        assert torch.equal(depth, self.targets.depth)  # the network sees the re-rendered depth image
        flow = self.scale * self.targets.flow
        return stand_in_output([flow], [torch.ones_like(flow)], image, depth, return_features)


@pytest.fixture(scope="module")
def batch():
    frames = SyntheticScenes(2, seed=11, image_size=(64, 208), scan="fov")
    ds = CalibrationDataset(frames, image_size=(64, 208), split="test", seed=3, max_points=4000)
    return collate_calibration([ds[0], ds[1]])


def _rounds(batch, monkeypatch, scale: float, rounds: int):
    oracle = OracleNet(scale)
    calibrator = DXQCalibrator(oracle, GaussNewtonPose(prior_strength=0.0), refinement_rounds=rounds)
    render_the_truth_into(oracle, batch["T_gt"], monkeypatch)  # what the calibrator renders + the true flow
    result = calibrator(batch["image"], batch["points"], batch["K"], batch["T_init"], batch["point_mask"])
    assert oracle.calls == rounds and result.diagnostics["ok"].all() and len(result.rounds) == rounds
    return calibration_error(result.T_pred.double(), batch["T_gt"].double())


def test_exact_flow_stays_exact_over_rounds(batch, monkeypatch):
    for rounds in (1, 3):
        err = _rounds(batch, monkeypatch, 1.0, rounds)
        assert err["E_r"].max() < 1e-3 and err["E_t"].max() < 1e-2


def test_each_round_removes_its_share_of_the_remaining_error(batch, monkeypatch):
    start = calibration_error(batch["T_init"].double(), batch["T_gt"].double())["E_r"]
    one = _rounds(batch, monkeypatch, 0.5, 1)["E_r"]
    two = _rounds(batch, monkeypatch, 0.5, 2)["E_r"]
    assert start.min() > 1.0
    ratio_one, ratio_two = (one / start), (two / start)
    assert torch.all((ratio_one > 0.35) & (ratio_one < 0.65)), ratio_one
    assert torch.all((ratio_two > 0.12) & (ratio_two < 0.4)), ratio_two


def test_rounds_must_be_positive():
    with pytest.raises(ValueError, match="refinement_rounds"):
        DXQNetModule.from_hparams(dict(size="small", refinement_rounds=0))


def test_refinement_with_a_real_network_reuses_the_image_features_exactly(batch, monkeypatch):
    """Rounds 2..4 reuse round 1's RGB features: the estimate is bit-identical to encoding the image
    again in every round (the reference: the same calibrator with the cache handed nothing)."""
    torch.manual_seed(0)
    calibrator = DXQCalibrator.from_hparams(dict(size="small", iterations=2), refinement_rounds=4).eval()
    args = (batch["image"], batch["points"], batch["K"], batch["T_init"], batch["point_mask"])
    encodings = []
    calibrator.net.rgb_encoder.register_forward_hook(lambda *_: encodings.append(1))
    with torch.no_grad():
        cached = calibrator(*args)
        assert len(encodings) == 1  # the image encoded once for four passes
        original = DXQCalibrator.predict
        monkeypatch.setattr(DXQCalibrator, "predict", lambda self, image, depth, return_features=False,
                            rgb_features=None, iterations=None: original(self, image, depth, return_features))  # fmt: skip
        encoded_again = calibrator(*args)
    assert len(encodings) == 1 + 4
    assert len(cached.rounds) == 4
    assert torch.equal(cached.T_pred, encoded_again.T_pred)


def test_later_rounds_run_the_gru_refinement_iterations_times(batch):
    """``refinement_iterations``: round 1 runs the network's own GRU iterations, every later round its
    own count (counted at the update block); equal to the network's, it is the default, bit for bit."""
    torch.manual_seed(0)
    weights = DXQCalibrator.from_hparams(dict(size="small", iterations=4)).net.state_dict()
    args = (batch["image"], batch["points"], batch["K"], batch["T_init"], batch["point_mask"])
    results = {}
    for later in (None, 4, 2):
        calibrator = DXQCalibrator.from_hparams(dict(size="small", iterations=4), refinement_rounds=3,
                                                refinement_iterations=later).eval()  # fmt: skip
        calibrator.net.load_state_dict(weights)
        updates = []
        calibrator.net.update_block.register_forward_hook(lambda *_: updates.append(1))
        with torch.no_grad():
            results[later] = calibrator(*args)
        assert len(updates) == 4 + 2 * (4 if later is None else later)
    assert torch.equal(results[None].T_pred, results[4].T_pred)
    assert not torch.equal(results[None].T_pred, results[2].T_pred)
    assert torch.equal(results[None].rounds[0], results[2].rounds[0])  # round 1 untouched


def test_refinement_iterations_must_be_positive():
    with pytest.raises(ValueError, match="refinement_iterations"):
        DXQNetModule.from_hparams(dict(size="small", refinement_iterations=0))
