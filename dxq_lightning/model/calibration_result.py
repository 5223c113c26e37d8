"""What a :class:`~dxq_lightning.model.DXQCalibrator` returns for a batch of frames."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["CalibrationResult"]


@dataclass
class CalibrationResult:
    """What :meth:`~dxq_lightning.model.DXQCalibrator.forward` returns.

    ``T_pred`` and ``diagnostics`` are the last round's; the per-point fields are round 1's,
    whose pixels are those of the caller's ``T_init`` (so they can be compared with the input).

    Attributes:
        T_pred: ``(B, 4, 4)`` the estimated extrinsic (LiDAR to camera).
        T_init: ``(B, 4, 4)`` the extrinsic the first round started from.
        uv_init: ``(B, N, 2)`` the points' pixels under ``T_init``.
        corrected: ``(B, N, 2)`` the flow-corrected pixels ``p_hat = uv_init + flow``.
        flow: ``(B, N, 2)`` the network's flow at the points (pixels).
        sigma: ``(B, N, 2)`` its uncertainty at the points (pixels).
        visible: ``(B, N)`` bool, points that own their pixel (the pose layer's candidates).
        weights: ``(B, N)`` or ``(B, N, 2)`` the pose layer's weights (0: unused).
        kept: ``(B, N)`` bool, the points the uncertainty gate keeps (either component with a
            per-axis gate), whatever ``inference_weighting`` is.
        kept_points: ``(B,)`` number of kept points.
        mean_sigma_kept: ``(B,)`` mean sigma (pixels) of the kept points.
        diagnostics: ``(B,)`` tensors ``rms_px`` (NaN for EPnP), ``effective_points`` (the RANSAC
            inlier count for EPnP), ``ok`` and, for Gauss-Newton, ``condition``.
        flow_map: ``(B, 2, H, W)`` the network's last flow (round 1; with ``flip_averaging``, fused).
        sigma_map: ``(B, 2, H, W)`` its uncertainty (round 1).
        rounds: ``[(B, 4, 4)]`` the estimate after each round.
        features: ``(f_depth, f_rgb)`` each ``(B, C, H/8, W/8)`` (round 1), with ``return_features``.
    """

    T_pred: torch.Tensor
    T_init: torch.Tensor
    uv_init: torch.Tensor
    corrected: torch.Tensor
    flow: torch.Tensor
    sigma: torch.Tensor
    visible: torch.Tensor
    weights: torch.Tensor
    kept: torch.Tensor
    kept_points: torch.Tensor
    mean_sigma_kept: torch.Tensor
    diagnostics: dict[str, torch.Tensor]
    flow_map: torch.Tensor
    sigma_map: torch.Tensor
    rounds: list[torch.Tensor] = field(default_factory=list)
    features: tuple[torch.Tensor, torch.Tensor] | None = None
