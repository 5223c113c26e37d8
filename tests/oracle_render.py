"""Oracle-network tests of the calibrator: make its rendering also record the true flow."""

from __future__ import annotations

import torch

from dxq_lightning.geometry import render_calibration_targets
from dxq_lightning.model import DXQCalibrator


def render_the_truth_into(oracle: torch.nn.Module, T_gt: torch.Tensor, monkeypatch) -> None:
    """Patch :meth:`DXQCalibrator.render` to render against ``T_gt`` (B, 4, 4) instead of the start,
    and to leave those targets on ``oracle.targets``: its depth image is what the calibrator renders
    (it does not depend on ``T_gt``), its flow the true flow from that start."""

    def rendering_the_truth(points, K, T_init, image_size, point_mask=None, intensity=None):
        oracle.targets = render_calibration_targets(
            points.float(), K.float(), T_gt.float(), T_init.float(), *image_size, point_mask=point_mask,
            intensity=intensity,
        )
        return oracle.targets

    monkeypatch.setattr(DXQCalibrator, "render", staticmethod(rendering_the_truth))
