"""Diagnostic probes of a run, as a Lightning callback: per-axis flow quality and a training panel.

A model can correct pitch and roll from the vertical flow alone while the horizontal flow, which
carries yaw and most of the translation, is still missing. :class:`DiagnosticProbes` measures,
on every validation and test, the network's flow at the points per axis (``{stage}_flow_*``),
where the encoders' correlation peaks (``{stage}_match_*``: is the horizontal offset learnt, by
which part?) and, in validation, the encoders' own matching loss (``val_feature_loss``); during
training it logs an image panel every ``panel_every_n_steps`` steps.
:class:`~dxq_lightning.training.DXQNetModule` adds it to every trainer (``configure_callbacks``).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch

from dxq_lightning.geometry import gather_pixels, project_points
from dxq_lightning.training.flow_metrics import FlowAxisMetrics, cell_mean_flow, correlation_peak_flow
from dxq_lightning.training.losses import feature_matching_loss

__all__ = ["HEADLINE_SUFFIXES", "DiagnosticProbes", "calibration_panel"]

HEADLINE_SUFFIXES = (
    "E_t_mean",
    "E_t_median",
    "E_r_mean",
    "E_r_median",
    "uncertainty_r2",
    "uncertainty_spearman",
    "u_err",
    "v_err",
)
"""The metrics Lightning prints after ``dxq test`` (everything is in the written report)."""


class DiagnosticProbes(L.Callback):
    """Per-axis flow and matching metrics in validation and test, and the training panel.

    Args:
        panel_every_n_steps: log an image panel every N training steps (0 disables; TensorBoard only).
    """

    def __init__(self, panel_every_n_steps: int = 0) -> None:
        self.panel_every_n_steps = int(panel_every_n_steps)
        self.flow_axes = FlowAxisMetrics()
        self.match_axes = FlowAxisMetrics()

    # -- evaluation --------------------------------------------------------------------------
    def _update(self, pl_module, result, batch, stage: str) -> None:
        t = batch["targets"]
        for metric in (self.flow_axes, self.match_axes):
            metric.to(t.flow.device)
        visible, flow_gt = t.visible, gather_pixels(t.flow, t.pixel)
        self.flow_axes.update(result.flow[visible], flow_gt[visible])
        f_depth, f_rgb = result.features
        stride = t.flow.shape[-1] // f_depth.shape[-1]
        peak = correlation_peak_flow(f_depth.float(), f_rgb.float(), pl_module.net.radius) * stride
        cell_flow, has_flow = cell_mean_flow(t.flow, t.mask, stride)
        has_flow = has_flow[:, 0]
        self.match_axes.update(peak.permute(0, 2, 3, 1)[has_flow], cell_flow.permute(0, 2, 3, 1)[has_flow])
        if stage == "val":  # the encoders' own objective, comparable across stages
            generator = torch.Generator().manual_seed(0)  # the same query cells every validation
            loss = feature_matching_loss(f_depth, f_rgb, t.flow, t.mask, generator=generator)
            pl_module.log("val_feature_loss", loss, batch_size=batch["image"].shape[0])

    def _log(self, pl_module, stage: str) -> None:
        logs = {}
        for name, metric in (("flow", self.flow_axes), ("match", self.match_axes)):
            logs.update({f"{stage}_{name}_{k}": v for k, v in metric.compute().items() if k != "n"})
            metric.reset()
        if stage == "test":
            logs = {k: v for k, v in logs.items() if k.endswith(HEADLINE_SUFFIXES)}
        pl_module.log_dict({k: v.float() for k, v in logs.items()}, sync_dist=False)  # already gathered

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._update(pl_module, outputs, batch, "val")

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        self._log(pl_module, "val")

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        self._update(pl_module, outputs, batch, "test")

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        self._log(pl_module, "test")

    # -- the training panel ------------------------------------------------------------------
    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        every = self.panel_every_n_steps
        # The step that produced ``outputs`` is global_step - 1 once the optimizer has stepped.
        step = pl_module.global_step - 1
        if not every or step % every or not isinstance(outputs, dict) or "flow" not in outputs:
            return
        experiment = getattr(pl_module.logger, "experiment", None)
        if not trainer.is_global_zero or not hasattr(experiment, "add_image"):
            return  # CSV logger: scalars only
        with torch.no_grad():
            flow, sigma = outputs["flow"], outputs["sigma"]
            T_pred, _, sigma_pts, visible = pl_module.solve_pose(batch, flow, sigma, mode="gated")
            first = [batch["points"][:1].float(), T_pred[:1].float(), batch["K"][:1].float()]
            uv_pred, _, _ = project_points(*first)
        panel = calibration_panel(batch, 0, uv_pred[0], sigma_pts[0].mean(-1), visible[0])
        experiment.add_image("calibration_panel", panel, step, dataformats="HWC")


def calibration_panel(
    batch: dict[str, Any], b: int, uv_pred: torch.Tensor, sigma_pts: torch.Tensor, visible: torch.Tensor
) -> np.ndarray:
    """Four rows: miscalibrated, predicted and ground-truth projections, and the uncertainty.

    Args:
        batch: a batch after ``on_after_batch_transfer`` (holds ``targets``).
        b: which sample of the batch.
        uv_pred: ``(N, 2)`` pixels of the points under the predicted extrinsic.
        sigma_pts: ``(N,)`` per-point uncertainty (sigma in pixels).
        visible: ``(N,)`` bool, points that own a pixel in the miscalibrated depth image.

    Returns:
        ``(4 H, W, 3)`` uint8 RGB.
    """
    from dxq_lightning.calibration.visualize import label, overlay_points, stack_panels

    t = batch["targets"]
    image = (batch["image"][b].permute(1, 2, 0).detach().cpu().float().numpy() * 255).astype(np.uint8)
    mask = batch["point_mask"][b].cpu().numpy()
    points = batch["points"][b].detach().cpu().double()
    T_gt = batch["T_gt"][b].detach().cpu().double()
    # Colour by the true inverse depth in every row, so the rows differ only in position.
    inv_depth = (1.0 / (points @ T_gt[:3, :3].T + T_gt[:3, 3])[:, 2].clamp(min=0.1)).numpy()
    vis = visible.cpu().numpy()
    vmin, vmax = float(np.percentile(inv_depth[mask], 2)), float(np.percentile(inv_depth[mask], 98))

    def draw(uv: torch.Tensor, values: np.ndarray, keep: np.ndarray, text: str, **kw) -> np.ndarray:
        uv_np = uv.detach().cpu().double().numpy()[keep]
        return label(overlay_points(image, uv_np, values[keep], **kw), text)

    rows = [
        draw(t.uv_init[b], inv_depth, mask, "miscalibrated (T_init)", vmin=vmin, vmax=vmax),
        draw(uv_pred, inv_depth, mask, "predicted (T_pred)", vmin=vmin, vmax=vmax),
        draw(t.uv_gt[b], inv_depth, mask, "ground truth (T_gt)", vmin=vmin, vmax=vmax),
        draw(t.uv_init[b], sigma_pts.detach().cpu().double().numpy(), vis, "uncertainty sigma (red = high)"),
    ]
    return stack_panels(rows)
