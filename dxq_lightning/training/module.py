"""The DXQ-Net LightningModule: thin glue around plain modules and functions.

Per batch (docs/design.md §1): render the miscalibrated depth image and the ground-truth flow on
the device -> network -> flow and uncertainty at the points -> pose layer -> losses or
metrics. Every piece is testable without a Trainer; this file only wires them.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Literal

import lightning as L
import torch
from torchmetrics import CatMetric

from dxq_lightning.geometry import gather_pixels, project_points
from dxq_lightning.model import CalibratorSettings, DXQCalibrator
from dxq_lightning.model.gauss_newton import DEFAULT_PRIOR_SIGMAS
from dxq_lightning.training.checkpoints import collect_rng_states, load_network_weights, restore_rng_states
from dxq_lightning.training.flow_metrics import FlowAxisMetrics, cell_mean_flow, correlation_peak_flow
from dxq_lightning.training.losses import DXQLoss, feature_matching_loss
from dxq_lightning.training.metrics import CalibrationMetrics, UncertaintyErrorCorrelation
from dxq_lightning.training.reports import TestReport

logger = logging.getLogger(__name__)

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


class DXQNetModule(L.LightningModule):
    """DXQ-Net: probabilistic calibration flow + differentiable Gauss-Newton pose layer.

    The paper's ablation (Table 3) is three settings of this module:

    - ``base`` (CFNet): ``pose_loss=False, uncertainty="none", pose_solver="epnp_ransac"``;
    - ``+ differentiable loss``: ``pose_loss=True, uncertainty="none"``;
    - ``+ quality aware`` (full DXQ-Net, the default): ``pose_loss=True, uncertainty="laplace"``.

    Args:
        size: network size, ``"paper"`` or ``"small"`` (CPU training and tests).
        iterations: GRU iterations N (paper: 12).
        corr: ``"all_pairs"`` correlation volume or ``"on_demand"`` lookup (same numbers, less memory).
        radius: correlation lookup radius.
        size_config: overrides of the network's channel sizes.
        encoder_init: ``"mirrored"`` starts the depth encoder as a copy of the RGB encoder
            (separate weights, shared starting point); see :class:`~dxq_lightning.model.DXQNet`.
        depth_dilation: odd ``k`` of a ``k x k`` max filter densifying the depth input (1: none, the
            paper); see :class:`~dxq_lightning.model.DXQNet`.
        context_input: what the context encoder sees: ``"depth_rgb"`` (default: the depth image and
            the pixel-aligned RGB image) or ``"depth"`` (the depth image only, as RAFT's context
            encoder sees only its first image); see :class:`~dxq_lightning.model.DXQNet`.
        uncertainty: flow-loss uncertainty term: ``"laplace"`` (NLL ``|e|/sigma + log sigma``),
            ``"paper"`` (the paper's literal ``Q|e| + 1/Q`` with ``Q = 1/sigma``) or ``"none"``.
        pose_loss: add the geodesic loss through the differentiable pose layer.
        pose_solver: evaluation solver, ``"gauss_newton"`` (gated) or ``"epnp_ransac"`` (CFNet).
        flow_weight: lambda_f.
        pose_weight: lambda_g (the geodesic loss is in metres + radians).
        pose_translation_weight: weight of the geodesic loss's metre part against its radian part
            (1: the paper's plain ``|Log|_1``). Raising it stresses the depth-dependent part of the flow,
            which is all that tells a lateral shift from a yaw turn.
        gamma: flow-loss decay over iterations (paper: 0.8).
        nll_beta: beta-NLL weighting of the uncertainty loss (0: the plain NLL; 1: the flow gets
            the plain L1 gradient), see :func:`~dxq_lightning.training.losses.flow_loss`.
        feature_loss_weight: weight of the auxiliary correlation cross-entropy
            (:func:`~dxq_lightning.training.losses.feature_matching_loss`, not in the paper; 0 disables).
        feature_warmup_steps: the first N optimizer steps train only the two encoders, with
            that cross-entropy alone (not in the paper; 0, the default, disables). Such a step
            skips the context encoder, the GRU and the pose layer, so it costs a fraction of a
            full step (about a quarter on the CPU), and the correlation the GRU later reads is
            already informative. Under DDP the skipped parameters get no gradient in those steps:
            use ``strategy: ddp_find_unused_parameters_true``.
        gn_iterations: Gauss-Newton iterations.
        pose_prior_strength: Gaussian prior on the correction of ``T_init`` in the pose layer
            (MAP instead of least squares; not in the paper, 0 disables), see
            :class:`~dxq_lightning.model.GaussNewtonPose`. Useful while the flow is still
            too noisy to observe the translation (short CPU training).
        pose_prior_sigmas: the prior's ``(sigma_t, sigma_r)`` in metres and radians (default:
            the standard deviation of uniform +-10 cm / +-5 deg perturbations).
        pose_huber_delta: Huber kernel of the pose layer on each point's residual (pixels at the
            network's input size; not in the paper, ``None`` disables): a point whose corrected
            pixel stays more than ``delta`` from its reprojection pulls with weight ``delta / |r|``,
            so the few points with a gross flow error cannot drag the pose. Used in training too.
        gate_threshold: inference gate on the normalised uncertainty (paper: 0.5).
        gate_normalisation: ``"rank"`` (default) or ``"minmax"``, see
            :func:`~dxq_lightning.model.weights_from_uncertainty`.
        gate_per_axis: gate each flow component on its own uncertainty (not in the paper,
            which gates points): the pose layer then takes ``u`` from the points most certain in
            ``u`` and ``v`` from those most certain in ``v``; see
            :func:`~dxq_lightning.model.weights_from_uncertainty`.
        inference_weighting: the Gauss-Newton weights at evaluation and in ``dxq calibrate``:
            ``"gated"`` (the paper: the gate keeps the more certain points, weight 1) or
            ``"weighted"`` (``1 / sigma^2`` per component, exactly as in training, so the pose
            layer sees at inference what the pose loss trained it on).
        refinement_rounds: rounds at evaluation (``validate``/``test``/``predict``; not in the
            paper, which runs once): round ``k > 1`` re-renders the depth image through round
            ``k - 1``'s estimate and runs the network and the pose layer again from there. Train
            with ``data.residual_fraction`` so the network has seen the small errors of later rounds.
        flip_averaging: at evaluation and in ``dxq calibrate``, also run the network on the
            left-right mirrored image and depth image and fuse the two flows by their uncertainty
            (not in the paper; twice the network's cost). Training never mirrors.
        ransac_reprojection_px: EPnP-RANSAC inlier threshold in pixels.
        lr: peak learning rate of AdamW + OneCycle (paper: 3e-5).
        weight_decay: AdamW weight decay (paper: 4e-4).
        pct_start: OneCycle warm-up fraction.
        panel_every_n_steps: log an image panel every N training steps (0 disables).
        init_from: checkpoint whose weights initialise the network before ``fit``
            (fine-tuning with a fresh optimizer and schedule).
    """

    def __init__(
        self,
        size: str = "paper",
        iterations: int = 12,
        corr: Literal["all_pairs", "on_demand"] = "all_pairs",
        radius: int = 4,
        size_config: dict[str, Any] | None = None,
        encoder_init: Literal["independent", "mirrored"] = "independent",
        depth_dilation: int = 1,
        context_input: Literal["depth_rgb", "depth"] = "depth_rgb",
        uncertainty: Literal["laplace", "paper", "none"] = "laplace",
        pose_loss: bool = True,
        pose_solver: Literal["gauss_newton", "epnp_ransac"] = "gauss_newton",
        flow_weight: float = 1.0,
        pose_weight: float = 10.0,
        pose_translation_weight: float = 1.0,
        gamma: float = 0.8,
        nll_beta: float = 0.0,
        feature_loss_weight: float = 0.0,
        feature_warmup_steps: int = 0,
        gn_iterations: int = 10,
        pose_prior_strength: float = 0.0,
        pose_prior_sigmas: tuple[float, float] = DEFAULT_PRIOR_SIGMAS,
        pose_huber_delta: float | None = None,
        gate_threshold: float = 0.5,
        gate_normalisation: Literal["rank", "minmax"] = "rank",
        gate_per_axis: bool = False,
        inference_weighting: Literal["gated", "weighted"] = "gated",
        refinement_rounds: int = 1,
        flip_averaging: bool = False,
        ransac_reprojection_px: float = 3.0,
        lr: float = 3e-5,
        weight_decay: float = 4e-4,
        pct_start: float = 0.05,
        panel_every_n_steps: int = 500,
        init_from: str | None = None,
    ) -> None:
        super().__init__()
        if int(feature_warmup_steps) < 0:
            raise ValueError(f"model.feature_warmup_steps must be >= 0, got {feature_warmup_steps}")
        if not pose_translation_weight >= 0:  # also rejects NaN
            raise ValueError(f"model.pose_translation_weight must be >= 0, got {pose_translation_weight}")
        if int(refinement_rounds) < 1:
            raise ValueError(f"model.refinement_rounds must be >= 1, got {refinement_rounds}")
        if pose_huber_delta is not None and not pose_huber_delta > 0:  # also rejects NaN
            raise ValueError(f"model.pose_huber_delta must be > 0 or null, got {pose_huber_delta}")
        self.save_hyperparameters()
        # The inference pipeline's parts are registered here, so the checkpoint keys stay
        # ``net.*`` / ``pose_layer.*``; :attr:`calibrator` runs them.
        calibrator = DXQCalibrator.from_hparams(self.hparams)
        self.net = calibrator.net
        self.pose_layer = calibrator.pose_layer
        for stage in ("val", "test"):
            setattr(self, f"{stage}_calibrated", CalibrationMetrics())
            setattr(self, f"{stage}_initial", CalibrationMetrics())
            setattr(self, f"{stage}_uncertainty", UncertaintyErrorCorrelation())
            # Per-axis diagnostics: the network's flow at the points, and the encoders'
            # correlation peak (is the horizontal offset learnt, by which part?).
            setattr(self, f"{stage}_flow_axes", FlowAxisMetrics())
            setattr(self, f"{stage}_match_axes", FlowAxisMetrics())
        self.test_index = CatMetric(nan_strategy="disable")
        self.test_diagnostics = CatMetric(nan_strategy="disable")  # EPnP has no rms: NaN kept
        self.test_report: TestReport | None = None
        self.test_report_dir: Path | None = None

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
        """Network only: ``(flows, sigmas)``, lists of N ``(B, 2, H, W)`` tensors."""
        return self.net(image, depth, iterations)

    @property
    def calibrator(self) -> DXQCalibrator:
        """The inference pipeline over this module's network and pose layer.

        Built on every access from the current ``hparams`` (cheap: it shares the parts), so a
        setting changed on ``module.hparams`` takes effect at once.
        """
        return DXQCalibrator(self.net, self.pose_layer, CalibratorSettings.from_hparams(self.hparams))

    def solve_pose(self, batch, flow: torch.Tensor, sigma: torch.Tensor, mode: str):
        """The calibrator's pose layer on the network's ``(B, 2, H, W)`` maps at the batch's points.

        ``mode="weighted"``: training (``1 / sigma^2``); ``"gated"``: evaluation (the gate, or the
        checkpoint's ``inference_weighting``; EPnP-RANSAC with ``pose_solver="epnp_ransac"``).

        Returns:
            ``(T_pred (B, 4, 4), diagnostics, sigma at the points (B, N, 2), visible (B, N))``.
        """
        T_pred, diagnostics, per_point = self.calibrator.solve_from_maps(
            batch["points"], batch["K"], batch["T_init"], batch["targets"], flow, sigma, mode=mode
        )
        return T_pred, diagnostics, per_point["sigma"], per_point["visible"]

    @property
    def criterion(self) -> DXQLoss:
        """The training loss with this module's weights (built from ``hparams``, no state of its own)."""
        hp = self.hparams
        return DXQLoss(
            flow_weight=hp.flow_weight,
            geodesic_weight=hp.pose_weight,
            translation_weight=hp.pose_translation_weight,
            gamma=hp.gamma,
            uncertainty=hp.uncertainty,
            nll_beta=hp.nll_beta,
            feature_weight=hp.feature_loss_weight,
        )

    def _calibrate(self, batch, return_features: bool = False):
        """The calibrator on a batch: rendered through ``T_init``, every refinement round."""
        return self.calibrator(
            batch["image"],
            batch["points"],
            batch["K"],
            batch["T_init"],
            point_mask=batch["point_mask"],
            return_features=return_features,
        )

    # -- training ----------------------------------------------------------------------------
    def training_step(self, batch, batch_idx):
        hp = self.hparams
        t = batch["targets"]
        if self.global_step < hp.feature_warmup_steps:
            return self._feature_warmup_step(batch)
        flows, sigmas, features = self.net(batch["image"], t.depth, return_features=True)
        T_pred = T_gt = None
        if hp.pose_loss:
            T_pred, _, _, _ = self.solve_pose(batch, flows[-1], sigmas[-1], mode="weighted")
            T_pred, T_gt = T_pred.double(), batch["T_gt"].double()  # the geodesic loss in float64
        loss, parts = self.criterion(
            flows, None if hp.uncertainty == "none" else sigmas, t.flow, t.mask, T_pred, T_gt, features
        )
        logs = {f"train_{k}": parts[k] for k in ("flow_loss", "feature_loss", "geodesic_loss", "loss") if k in parts}
        logs["train_epe"] = parts["flow_epe"]
        self.log_dict(logs, prog_bar=True, batch_size=batch["image"].shape[0])
        if hp.panel_every_n_steps and self.global_step % hp.panel_every_n_steps == 0:
            self._log_panel(batch, flows[-1], sigmas[-1])
        return loss

    def _feature_warmup_step(self, batch):
        """One step of ``feature_warmup_steps``: the encoders and the matching cross-entropy only."""
        t = batch["targets"]
        f_depth, f_rgb = self.net.encode(batch["image"], t.depth)
        loss = feature_matching_loss(f_depth, f_rgb, t.flow, t.mask)
        logs = {"train_feature_loss": loss.detach(), "train_loss": loss.detach()}
        self.log_dict(logs, prog_bar=True, batch_size=batch["image"].shape[0])
        return loss

    def configure_optimizers(self):
        hp = self.hparams
        optimizer = torch.optim.AdamW(self.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
        total = max(int(self.trainer.estimated_stepping_batches), 1) + 1
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=hp.lr,
            total_steps=total,
            pct_start=warmup_fraction(hp.pct_start, total),
            cycle_momentum=False,
            anneal_strategy="linear",
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    # -- evaluation --------------------------------------------------------------------------
    def _evaluate(self, batch, stage: str):
        t = batch["targets"]  # the ground truth, for the metrics only
        result = self._calibrate(batch, return_features=True)
        T_pred, diagnostics, (f_depth, f_rgb) = result.T_pred, result.diagnostics, result.features
        getattr(self, f"{stage}_calibrated").update(T_pred.double(), batch["T_gt"].double())
        getattr(self, f"{stage}_initial").update(batch["T_init"].double(), batch["T_gt"].double())
        # Round 1's flow at the points that have a ground-truth flow (visible under T_gt too).
        visible, flow_pts, flow_gt_pts = t.visible, result.flow, gather_pixels(t.flow, t.pixel)
        flow_err = (flow_pts - flow_gt_pts).norm(dim=-1)
        getattr(self, f"{stage}_uncertainty").update(result.sigma.mean(-1)[visible], flow_err[visible])
        getattr(self, f"{stage}_flow_axes").update(flow_pts[visible], flow_gt_pts[visible])
        stride = t.flow.shape[-1] // f_depth.shape[-1]
        peak = correlation_peak_flow(f_depth.float(), f_rgb.float(), self.hparams.radius) * stride
        cell_flow, has_flow = cell_mean_flow(t.flow, t.mask, stride)
        has_flow = has_flow[:, 0]
        getattr(self, f"{stage}_match_axes").update(
            peak.permute(0, 2, 3, 1)[has_flow], cell_flow.permute(0, 2, 3, 1)[has_flow]
        )
        if stage == "val":  # the encoders' own objective, comparable across stages
            generator = torch.Generator().manual_seed(0)  # the same query cells every validation
            loss_m = feature_matching_loss(f_depth, f_rgb, t.flow, t.mask, generator=generator)
            self.log("val_feature_loss", loss_m, batch_size=batch["image"].shape[0])
        return result

    def validation_step(self, batch, batch_idx):
        self._evaluate(batch, "val")

    def on_validation_epoch_end(self):
        self._log_stage("val")

    def test_step(self, batch, batch_idx):
        diagnostics = self._evaluate(batch, "test").diagnostics
        self.test_index.update(batch["index"].double())
        self.test_diagnostics.update(
            torch.stack(
                [
                    diagnostics["rms_px"].double(),
                    diagnostics["effective_points"].double(),
                    diagnostics["ok"].double(),
                ],
                dim=-1,
            )
        )

    def on_test_epoch_end(self):
        per_frame = {"initial": self.test_initial.per_frame(), "calibrated": self.test_calibrated.per_frame()}
        uncertainty_samples = self.test_uncertainty.samples()
        results = self._log_stage("test")
        index = self.test_index.compute().long().view(-1)
        self.test_report = TestReport(
            initial_stats=results["initial"],
            calibrated_stats=results["calibrated"],
            initial=per_frame["initial"],
            calibrated=per_frame["calibrated"],
            uncertainty_fit=results["uncertainty"],
            index=index,
            frame_ids=self._test_frame_ids(index),
            diagnostics=self.test_diagnostics.compute().view(-1, 3),
            uncertainty_samples=uncertainty_samples,
        )
        out_dir = Path(self.trainer.log_dir or self.trainer.default_root_dir)  # a collective under DDP
        self.test_report_dir = out_dir
        if self.trainer.is_global_zero:
            paths = self.test_report.write(out_dir)
            logger.info("test results written to %s", ", ".join(str(p) for p in paths))
        self.test_index.reset()
        self.test_diagnostics.reset()

    def _test_frame_ids(self, index: torch.Tensor) -> list[str] | None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if datamodule is None or not hasattr(datamodule, "dataset"):
            return None
        ids = getattr(datamodule.dataset("test").source, "frame_ids", None)
        return [ids[i] for i in index.tolist()] if ids is not None else None

    def _log_stage(self, stage: str) -> dict[str, Any]:
        calibrated = getattr(self, f"{stage}_calibrated")
        initial = getattr(self, f"{stage}_initial")
        uncertainty = getattr(self, f"{stage}_uncertainty")
        results = {"calibrated": calibrated.compute(), "initial": initial.compute()}
        results["uncertainty"] = {k: v for k, v in uncertainty.compute().items()}
        axes = {"flow": getattr(self, f"{stage}_flow_axes"), "match": getattr(self, f"{stage}_match_axes")}
        logs = {f"{stage}_{k}": v for k, v in results["calibrated"].items()}
        for name, metric in axes.items():
            values = metric.compute()
            logs.update({f"{stage}_{name}_{k}": v for k, v in values.items() if k != "n"})
            metric.reset()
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
        calibrated.reset()
        initial.reset()
        uncertainty.reset()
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

    # -- pictures ----------------------------------------------------------------------------
    def _log_panel(self, batch, flow: torch.Tensor, sigma: torch.Tensor) -> None:
        experiment = getattr(self.logger, "experiment", None)
        if not self.trainer.is_global_zero or not hasattr(experiment, "add_image"):
            return  # CSV logger: scalars only
        from dxq_lightning.training.reports import calibration_panel

        with torch.no_grad():
            T_pred, _, sigma_pts, visible = self.solve_pose(batch, flow.detach(), sigma.detach(), mode="gated")
            uv_pred, _, _ = project_points(
                batch["points"][:1].float(), T_pred[:1].float(), batch["K"][:1].float()
            )
        panel = calibration_panel(batch, 0, uv_pred[0], sigma_pts[0].mean(-1), visible[0])
        experiment.add_image("calibration_panel", panel, self.global_step, dataformats="HWC")


def warmup_fraction(pct_start: float, total_steps: int) -> float:
    """OneCycle's warm-up fraction, widened so the warm-up lasts at least two steps.

    ``torch.optim.lr_scheduler.OneCycleLR`` divides by ``pct_start * total_steps - 1``, which is 0
    (a ZeroDivisionError) or negative (a nonsense schedule) for short runs such as a fine-tune
    of 20 steps at ``pct_start=0.05``.
    """
    if total_steps <= 3:
        return 0.75  # phase ends at 0.75 T - 1 and T - 1: both steps non-zero
    return min(max(pct_start, 2.0 / total_steps), 0.5)
