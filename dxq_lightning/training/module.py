"""The DXQ-Net LightningModule: thin glue around plain modules and functions.

Per batch (docs/design.md §1): render the miscalibrated depth image and the ground-truth flow on
the device -> network -> flow and uncertainty at the points -> pose layer -> losses or
metrics. Every piece is testable without a Trainer; this file only wires them. The settings are
five typed groups (:mod:`dxq_lightning.model.config`, :mod:`dxq_lightning.training.settings`),
each declared and checked once; the per-axis probes and the training panel are a callback
(:class:`~dxq_lightning.training.probes.DiagnosticProbes`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, TypeVar

import lightning as L
import torch
from torch import nn
from torchmetrics import CatMetric, MetricCollection

from dxq_lightning.geometry import gather_pixels
from dxq_lightning.model import CalibratorSettings, DXQCalibrator
from dxq_lightning.model.config import NetworkConfig, PoseLayerConfig, nested_hparams
from dxq_lightning.training.losses import DXQLoss, feature_matching_loss
from dxq_lightning.training.metrics import CalibrationMetrics, UncertaintyErrorCorrelation
from dxq_lightning.training.probes import HEADLINE_SUFFIXES, DiagnosticProbes
from dxq_lightning.training.reports import TestReport
from dxq_lightning.training.resume import collect_rng_states, load_network_weights, restore_rng_states
from dxq_lightning.training.settings import LossConfig, OptimConfig, warmup_fraction

logger = logging.getLogger(__name__)

__all__ = ["DXQNetModule", "warmup_fraction"]

Config = TypeVar("Config")

CONFIG_TYPES = {
    "network": NetworkConfig,
    "pose_layer": PoseLayerConfig,
    "inference": CalibratorSettings,
    "loss": LossConfig,
    "optim": OptimConfig,
}
"""The module's setting groups (the sections of its hyper-parameters) and their types."""


def _as_config(kind: type[Config], value: Config | Mapping[str, Any] | None, name: str) -> Config:
    """``value`` as a ``kind``: an instance, a mapping of its fields (a checkpoint's), or None (defaults)."""
    if value is None:
        return kind()
    if isinstance(value, kind):
        return value
    if isinstance(value, Mapping):
        try:
            return kind(**value)
        except TypeError as err:
            raise ValueError(f"model.{name}: {err}") from None
    raise ValueError(f"model.{name}: expected a {kind.__name__} or a mapping, got {type(value).__name__}")


class DXQNetModule(L.LightningModule):
    """DXQ-Net: probabilistic calibration flow + differentiable Gauss-Newton pose layer.

    The paper's ablation (Table 3) is three settings of this module:

    - ``base`` (CFNet): ``loss.pose_loss=False, inference.uncertainty="none",
      inference.pose_solver="epnp_ransac"``;
    - ``+ differentiable loss``: ``loss.pose_loss=True, inference.uncertainty="none"``;
    - ``+ quality aware`` (full DXQ-Net, the default): ``loss.pose_loss=True,
      inference.uncertainty="laplace"``.

    Args:
        network: the flow network (:class:`~dxq_lightning.model.config.NetworkConfig`).
        pose_layer: the Gauss-Newton layer (:class:`~dxq_lightning.model.config.PoseLayerConfig`),
            in training and at inference.
        inference: how the flow becomes a pose at evaluation and in ``dxq calibrate``
            (:class:`~dxq_lightning.model.CalibratorSettings`: solver, gate, weighting, refinement
            rounds, flip averaging); its ``uncertainty`` is also the training loss's.
        loss: the training loss (:class:`~dxq_lightning.training.settings.LossConfig`).
        optim: AdamW + OneCycle and the encoder warm-up
            (:class:`~dxq_lightning.training.settings.OptimConfig`).
        panel_every_n_steps: log an image panel every N training steps (0 disables).
        init_from: checkpoint whose network weights initialise the network before ``fit``
            (fine-tuning with a fresh optimizer and schedule).

    Each group may also be given as a mapping of its fields (a checkpoint's hyper-parameters);
    :meth:`from_hparams` also reads the flat hyper-parameters of earlier checkpoints.
    """

    def __init__(
        self,
        network: NetworkConfig = NetworkConfig(),
        pose_layer: PoseLayerConfig = PoseLayerConfig(),
        inference: CalibratorSettings = CalibratorSettings(),
        loss: LossConfig = LossConfig(),
        optim: OptimConfig = OptimConfig(),
        panel_every_n_steps: int = 500,
        init_from: str | None = None,
    ) -> None:
        super().__init__()
        given = dict(network=network, pose_layer=pose_layer, inference=inference, loss=loss, optim=optim)
        configs = {name: _as_config(CONFIG_TYPES[name], value, name) for name, value in given.items()}
        self.save_hyperparameters()
        for name, config in configs.items():  # plain values: the checkpoint loads with weights_only=True
            self.hparams[name] = asdict(config)
        self.loss_config: LossConfig = configs["loss"]
        self.optim_config: OptimConfig = configs["optim"]
        # The inference pipeline's parts are registered here, so the checkpoint keys stay
        # ``net.*`` / ``pose_layer.*``; the calibrator that runs them is held, not registered.
        net, pose = configs["network"].build(), configs["pose_layer"].build()
        calibrator = DXQCalibrator(net, pose, configs["inference"])
        self.net = calibrator.net
        self.pose_layer = calibrator.pose_layer
        object.__setattr__(self, "_calibrator", calibrator)
        self.criterion: DXQLoss = self.loss_config.criterion(configs["inference"].uncertainty)
        self.stage_metrics = nn.ModuleDict({stage: self._stage_metrics(stage) for stage in ("val", "test")})
        self.test_report: TestReport | None = None
        self.test_report_dir: Path | None = None

    @staticmethod
    def _stage_metrics(stage: str) -> MetricCollection:
        metrics = {
            "calibrated": CalibrationMetrics(),
            "initial": CalibrationMetrics(),
            "uncertainty": UncertaintyErrorCorrelation(),
        }
        if stage == "test":  # the report's per-frame rows
            metrics["index"] = CatMetric(nan_strategy="disable")
            metrics["diagnostics"] = CatMetric(nan_strategy="disable")  # EPnP has no rms: NaN kept
        return MetricCollection(metrics, compute_groups=False)

    @classmethod
    def from_hparams(cls, hparams: Mapping[str, Any]) -> DXQNetModule:
        """The module a checkpoint's ``hyper_parameters`` describe, nested or flat (earlier checkpoints).

        Raises:
            ValueError: a name the module does not take, or a value its settings refuse
                (:func:`~dxq_lightning.training.hparams_check.check_hyper_parameters` names the
                first offending value of an untrusted file before anything is built).
        """
        nested = nested_hparams(hparams)
        nested.pop("_instantiator", None)
        try:
            return cls(**nested)
        except TypeError as err:
            raise ValueError(f"hyper_parameters: {err}") from None

    @property
    def calibrator(self) -> DXQCalibrator:
        """The inference pipeline over this module's network and pose layer (one object, held)."""
        return self._calibrator

    def configure_callbacks(self) -> list[L.Callback]:
        return [DiagnosticProbes(self.hparams.panel_every_n_steps)]

    # -- fine-tuning -------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        # Runs before Lightning restores a --ckpt_path, so resuming still wins over init_from.
        if stage == "fit" and self.hparams.init_from:
            load_network_weights(self, self.hparams.init_from)

    # -- exact resume ------------------------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # Training perturbations and the shuffling order come from the global RNGs; saving
        # them makes "k steps + resume + m steps" identical to "k + m steps" (at epoch ends).
        checkpoint["dxq_rng_states"] = collect_rng_states()

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if "dxq_rng_states" in checkpoint:
            restore_rng_states(checkpoint["dxq_rng_states"])

    # -- the shared forward pass -------------------------------------------------------------
    # Every batch arrives with ``batch["targets"]`` (depth image and ground-truth flow), rendered
    # on the device by DXQDataModule.on_after_batch_transfer (dxq_lightning.data.dataset.
    # render_batch_targets, which callers without a Trainer use directly).
    def forward(self, image: torch.Tensor, depth: torch.Tensor, iterations: int | None = None):
        """Network only: ``(flows, sigmas)``, lists of N ``(B, 2, H, W)`` tensors; ``depth`` is the LiDAR
        input (``(B, 1 or 2, H, W)``, :meth:`~dxq_lightning.model.DXQCalibrator.lidar_input`)."""
        return self.net(image, depth, iterations)

    def solve_pose(self, batch, flow: torch.Tensor, sigma: torch.Tensor, mode: str):
        """The calibrator's pose layer on the network's ``(B, 2, H, W)`` maps at the batch's points.

        ``mode="weighted"``: training (``1 / sigma^2``); ``"gated"``: evaluation (the gate, or the
        ``inference.inference_weighting``; EPnP-RANSAC with ``inference.pose_solver="epnp_ransac"``).

        Returns:
            ``(T_pred (B, 4, 4), diagnostics, sigma at the points (B, N, 2), visible (B, N))``.
        """
        T_pred, diagnostics, per_point = self.calibrator.solve_from_maps(
            batch["points"], batch["K"], batch["T_init"], batch["targets"], flow, sigma, mode=mode
        )
        return T_pred, diagnostics, per_point["sigma"], per_point["visible"]

    def _calibrate(self, batch, return_features: bool = False):
        """The calibrator on a batch: rendered through ``T_init``, every refinement round."""
        return self.calibrator(
            batch["image"],
            batch["points"],
            batch["K"],
            batch["T_init"],
            point_mask=batch["point_mask"],
            return_features=return_features,
            intensity=batch.get("intensity"),
        )

    # -- training ----------------------------------------------------------------------------
    def training_step(self, batch, batch_idx):
        """The loss, and the last flow and sigma maps (detached) for the probes' panel."""
        t = batch["targets"]
        if self.global_step < self.optim_config.feature_warmup_steps:
            return self._feature_warmup_step(batch)
        flows, sigmas, features = self.net(
            batch["image"], self.calibrator.lidar_input(t), return_features=True,
            upsampled_iterations=self.loss_config.supervised_iterations,
        )  # fmt: skip
        T_pred = T_gt = None
        if self.loss_config.pose_loss:
            T_pred, _, _, _ = self.solve_pose(batch, flows[-1], sigmas[-1], mode="weighted")
            T_pred, T_gt = T_pred.double(), batch["T_gt"].double()  # the geodesic loss in float64
        trained_sigmas = None if self.calibrator.settings.uncertainty == "none" else sigmas
        loss, parts = self.criterion(flows, trained_sigmas, t.flow, t.mask, T_pred, T_gt, features)
        names = ("flow_loss", "feature_loss", "geodesic_loss", "loss")
        logs = {f"train_{k}": parts[k] for k in names if k in parts}
        logs["train_epe"] = parts["flow_epe"]
        self.log_dict(logs, prog_bar=True, batch_size=batch["image"].shape[0])
        return {"loss": loss, "flow": flows[-1].detach(), "sigma": sigmas[-1].detach()}

    def _feature_warmup_step(self, batch):
        """One step of ``optim.feature_warmup_steps``: the encoders and the matching cross-entropy only."""
        t = batch["targets"]
        f_depth, f_rgb = self.net.encode(batch["image"], self.calibrator.lidar_input(t))
        loss = feature_matching_loss(f_depth, f_rgb, t.flow, t.mask)
        logs = {"train_feature_loss": loss.detach(), "train_loss": loss.detach()}
        self.log_dict(logs, prog_bar=True, batch_size=batch["image"].shape[0])
        return {"loss": loss}

    def configure_optimizers(self):
        optim = self.optim_config
        optimizer = torch.optim.AdamW(self.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
        total = max(int(self.trainer.estimated_stepping_batches), 1) + 1
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=optim.lr,
            total_steps=total,
            pct_start=warmup_fraction(optim.pct_start, total),
            cycle_momentum=False,
            anneal_strategy="linear",
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    # -- evaluation --------------------------------------------------------------------------
    def _evaluate(self, batch, stage: str):
        """The calibrator on a batch with the stage's metrics updated; the result goes to the probes."""
        t = batch["targets"]  # the ground truth, for the metrics only
        result = self._calibrate(batch, return_features=True)
        metrics = self.stage_metrics[stage]
        T_gt = batch["T_gt"].double()
        metrics["calibrated"].update(result.T_pred.double(), T_gt)
        metrics["initial"].update(batch["T_init"].double(), T_gt)
        # Round 1's flow at the points that have a ground-truth flow (visible under T_gt too).
        flow_err = (result.flow - gather_pixels(t.flow, t.pixel)).norm(dim=-1)
        metrics["uncertainty"].update(result.sigma.mean(-1)[t.visible], flow_err[t.visible])
        return result

    def validation_step(self, batch, batch_idx):
        return self._evaluate(batch, "val")

    def on_validation_epoch_end(self):
        self._log_stage("val")

    def test_step(self, batch, batch_idx):
        result = self._evaluate(batch, "test")
        diagnostics = result.diagnostics
        metrics = self.stage_metrics["test"]
        metrics["index"].update(batch["index"].double())
        columns = [diagnostics[k].double() for k in ("rms_px", "effective_points", "ok")]
        metrics["diagnostics"].update(torch.stack(columns, dim=-1))
        return result

    def on_test_epoch_end(self):
        metrics = self.stage_metrics["test"]
        per_frame = {name: metrics[name].per_frame() for name in ("initial", "calibrated")}
        uncertainty_samples = metrics["uncertainty"].samples()
        index = metrics["index"].compute().long().view(-1)
        diagnostics = metrics["diagnostics"].compute().view(-1, 3)
        results = self._log_stage("test")
        self.test_report = TestReport(
            initial_stats=results["initial"],
            calibrated_stats=results["calibrated"],
            initial=per_frame["initial"],
            calibrated=per_frame["calibrated"],
            uncertainty_fit=results["uncertainty"],
            index=index,
            frame_ids=self._test_frame_ids(index),
            diagnostics=diagnostics,
            uncertainty_samples=uncertainty_samples,
        )
        out_dir = Path(self.trainer.log_dir or self.trainer.default_root_dir)  # a collective under DDP
        self.test_report_dir = out_dir
        if self.trainer.is_global_zero:
            paths = self.test_report.write(out_dir)
            logger.info("test results written to %s", ", ".join(str(p) for p in paths))

    def _test_frame_ids(self, index: torch.Tensor) -> list[str] | None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if datamodule is None or not hasattr(datamodule, "dataset"):
            return None
        ids = getattr(datamodule.dataset("test").source, "frame_ids", None)
        return [ids[i] for i in index.tolist()] if ids is not None else None

    def _log_stage(self, stage: str) -> dict[str, Any]:
        """Log the stage's statistics and reset its metrics; ``{"calibrated", "initial", "uncertainty"}``."""
        metrics = self.stage_metrics[stage]
        results = {name: metrics[name].compute() for name in ("calibrated", "initial", "uncertainty")}
        logs = {f"{stage}_{k}": v for k, v in results["calibrated"].items()}
        logs.update({f"{stage}_initial_{k}": v for k, v in results["initial"].items()})
        logs.update(
            {
                f"{stage}_uncertainty_{k}": torch.as_tensor(v, dtype=torch.float32)
                for k, v in results["uncertainty"].items()
            }
        )
        if stage == "test":  # the full table is printed and written by the TestReport
            logs = {k: v for k, v in logs.items() if k.endswith(HEADLINE_SUFFIXES)}
        # compute() already gathered the states of every rank.
        self.log_dict({k: v.float() for k, v in logs.items()}, sync_dist=False)
        metrics.reset()
        return results

    # -- prediction --------------------------------------------------------------------------
    def predict_step(self, batch, batch_idx):
        result = self._calibrate(batch)
        return {
            "frame_id": batch["frame_id"],
            "index": batch["index"],
            "T_init": batch["T_init"],
            "T_pred": result.T_pred,
            "T_gt": batch["T_gt"],
            "mean_sigma_kept": result.mean_sigma_kept,
            "rms_px": result.diagnostics["rms_px"],
            "kept_points": result.kept_points,
            "ok": result.diagnostics["ok"],
        }
