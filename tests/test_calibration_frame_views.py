"""What the report draws of a frame comes from the network's first pass: ``frame_views`` runs that pass
alone and gets exactly the first pass of a full four-pass calibration (the reference)."""

from __future__ import annotations

import numpy as np
import torch
from test_experiments_image_swap_control import synthetic_samples

from dxq_lightning.calibration.estimate import frame_views
from dxq_lightning.data.dataset import collate_calibration
from dxq_lightning.model import DXQCalibrator


def test_frame_views_are_the_first_pass_of_the_full_calibration_at_a_quarter_of_the_passes():
    torch.manual_seed(0)
    calibrator = DXQCalibrator.from_hparams(dict(size="small", iterations=2), refinement_rounds=4).eval()
    sample = synthetic_samples(1)[0]
    passes = []
    calibrator.net.depth_encoder.register_forward_hook(lambda *_: passes.append(1))
    with torch.no_grad():
        full = calibrator.calibrate_batch(collate_calibration([sample]))
    assert len(passes) == 4
    passes.clear()
    views = frame_views(calibrator, sample, np.eye(4), None)
    assert len(passes) == 1  # the first pass only
    assert calibrator.settings.refinement_rounds == 4  # the caller's calibrator is unchanged
    np.testing.assert_array_equal(views["uv_before"], full.uv_init[0].double().numpy())
    np.testing.assert_array_equal(views["sigma"], full.sigma[0].mean(-1).double().numpy())
    np.testing.assert_array_equal(views["sigma_map"], full.sigma_map[0].mean(0).double().numpy())
    np.testing.assert_array_equal(views["visible"], full.visible[0].numpy())
    np.testing.assert_array_equal(views["kept"], full.kept[0].numpy())
