"""One inference object: a camera image and a LiDAR scan at ``T_init`` in, an extrinsic out.

:class:`DXQCalibrator` is the whole DXQ-Net pipeline as a plain ``nn.Module``: render the sparse
inverse-depth image through ``T_init`` -> :class:`~dxq_lightning.model.DXQNet` (flow and sigma)
-> the per-point correspondences ``p_hat = p~ + F(p~)`` -> the uncertainty gate
(:func:`~dxq_lightning.model.weights_from_uncertainty`) -> Gauss-Newton
(:class:`~dxq_lightning.model.GaussNewtonPose`) or EPnP-RANSAC -> optionally more rounds, each
re-rendered through the last estimate. It needs no ground truth and no Lightning; the training
module (:class:`~dxq_lightning.training.DXQNetModule`) wraps the same object, so ``dxq test``,
``dxq calibrate``, the benchmarks and the notebook all run this code.

Its settings are a :class:`~dxq_lightning.model.CalibratorSettings`
(:mod:`~dxq_lightning.model.calibrator_settings`), its result a
:class:`~dxq_lightning.model.CalibrationResult` (:mod:`~dxq_lightning.model.calibration_result`), the
flip averaging's two helpers are in :mod:`~dxq_lightning.model.flip_averaging`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dxq_lightning.geometry import CalibrationTargets, gather_pixels, lidar_input, render_calibration_targets
from dxq_lightning.model.config import NetworkConfig, PoseLayerConfig, nested_hparams
from dxq_lightning.model.calibration_result import CalibrationResult
from dxq_lightning.model.calibrator_settings import CalibratorSettings
from dxq_lightning.model.dxqnet import DXQNet
from dxq_lightning.model.flip_averaging import fuse_flows, mirrored_flow
from dxq_lightning.model.gate import weights_from_uncertainty
from dxq_lightning.model.gauss_newton import GaussNewtonPose
from dxq_lightning.model.pnp_ransac import solve_pnp_ransac

__all__ = [
    "CalibrationResult",
    "CalibratorSettings",
    "DXQCalibrator",
    "fuse_flows",
    "mirrored_flow",
]


class DXQCalibrator(nn.Module):
    """DXQ-Net inference: the network, the gate and the pose layer (no learnable state of its own).

    Its ``state_dict`` keys are those of a DXQ-Net checkpoint (``net.*``, ``pose_layer.*``).

    Args:
        net: the flow network.
        pose_layer: the Gauss-Newton layer (default: ``GaussNewtonPose()``).
        settings: the inference settings (default: :class:`CalibratorSettings`'s).
        **overrides: settings to change, e.g. ``refinement_rounds=2``.
    """

    def __init__(
        self,
        net: DXQNet,
        pose_layer: GaussNewtonPose | None = None,
        settings: CalibratorSettings | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__()
        self.net = net
        self.pose_layer = GaussNewtonPose() if pose_layer is None else pose_layer
        settings = settings or CalibratorSettings()
        self.settings = dataclasses.replace(settings, **overrides) if overrides else settings

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_hparams(cls, hparams: Mapping[str, Any], **overrides: Any) -> DXQCalibrator:
        """A calibrator with random weights built from a checkpoint's ``hyper_parameters``.

        Only the ``network``, ``pose_layer`` and ``inference`` groups are read (nested or flat,
        :func:`~dxq_lightning.model.config.nested_hparams`); the training settings are ignored.
        """
        nested = nested_hparams(hparams)
        net = NetworkConfig(**(nested.get("network") or {})).build()
        layer = PoseLayerConfig(**(nested.get("pose_layer") or {})).build()
        return cls(net, layer, CalibratorSettings.from_hparams(nested, **overrides))

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, map_location: str | torch.device = "cpu", **overrides: Any
    ) -> DXQCalibrator:
        """Load a DXQ-Net ``.ckpt`` (read with ``torch.load(weights_only=True)``, no Lightning).

        Args:
            path: a checkpoint of ``dxq fit`` or ``dxq export-checkpoint``.
            map_location: device to put the calibrator on.
            **overrides: inference settings replacing the checkpoint's (``refinement_rounds=2``...).

        Raises:
            ValueError: naming the file, when it is missing, unsafe, unreadable, not a DXQ-Net
                checkpoint or its weights do not fit its own hyper-parameters.
        """
        from dxq_lightning.model.checkpoint import read_checkpoint

        return cls.from_checkpoint_dict(read_checkpoint(path), path, **overrides).to(map_location)

    @classmethod
    def from_checkpoint_dict(cls, checkpoint: Mapping[str, Any], path: str | Path, **overrides: Any) -> DXQCalibrator:
        """:meth:`from_checkpoint` for a checkpoint already read (``path`` names it in errors)."""
        try:
            calibrator = cls.from_hparams(checkpoint.get("hyper_parameters") or {}, **overrides)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: DXQ-Net checkpoint does not load ({type(err).__name__}: {err})") from None
        state = {k: v for k, v in checkpoint["state_dict"].items() if k.startswith(("net.", "pose_layer."))}
        try:
            calibrator.load_state_dict(state, strict=True)
        except RuntimeError as err:
            first = str(err).splitlines()[1:2] or [str(err)]
            raise ValueError(
                f"{path}: DXQ-Net checkpoint does not load (weights do not fit its hyper-parameters: "
                f"{first[0].strip()})"
            ) from None
        return calibrator.eval()

    def with_settings(self, **overrides: Any) -> DXQCalibrator:
        """The same network and pose layer (shared, not copied) with other inference settings,
        e.g. ``refinement_rounds=1`` where only the first pass is read."""
        return DXQCalibrator(self.net, self.pose_layer, self.settings, **overrides)

    @property
    def device(self) -> torch.device:
        param = next(self.net.parameters(), None)
        return torch.device("cpu") if param is None else param.device

    @property
    def smallest_input(self) -> int:
        """Smallest image side the network takes (its correlation pyramid must not vanish)."""
        return self.net.smallest_input

    @property
    def lidar_intensity(self) -> bool:
        """Whether the network takes the LiDAR intensity channel (``network.lidar_intensity``)."""
        return bool(getattr(self.net, "lidar_intensity", False))

    def lidar_input(self, targets: CalibrationTargets) -> torch.Tensor:
        """The network's LiDAR input ``(B, 1 or 2, H, W)`` from rendered targets
        (:func:`~dxq_lightning.geometry.lidar_input`)."""
        return lidar_input(targets, self.lidar_intensity)

    # -- the steps ---------------------------------------------------------------------------
    def predict(
        self, image: torch.Tensor, depth: torch.Tensor, return_features: bool = False,
        rgb_features: torch.Tensor | None = None, iterations: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:  # fmt: skip
        """The network's last flow and uncertainty maps (fused with the mirrored input's
        prediction when ``flip_averaging`` is set, :func:`fuse_flows`).

        The mirrored scene is as plausible an input as the original (a street seen in a mirror,
        a LiDAR scan symmetric in azimuth), and the network's errors on the two are only partly
        the same, so their fusion can be less noisy (on the synthetic test sets the pose changed
        within the noise: BENCHMARKS.md, "Flip averaging").

        Args:
            image: ``(B, 3, H, W)`` in ``[0, 1]``; depth: the LiDAR input :meth:`lidar_input`,
                ``(B, 1, H, W)`` sparse inverse depth (with the intensity, ``(B, 2, H, W)``; both
                channels are mirrored alike).
            return_features: also return the correlation features of the unmirrored pass.
            rgb_features: ``(B, C, H/8, W/8)`` the unmirrored image's RGB features from an earlier
                pass over the same image (``features[1]``), so that its encoder is not run again.
            iterations: GRU iterations (None: the network's own).

        Returns:
            ``(flow (B, 2, H, W), sigma (B, 2, H, W), features)``, ``features`` ``(f_depth, f_rgb)``
            each ``(B, C, H/8, W/8)`` or ``None``.
        """
        out = self.net(image, depth, iterations, return_features=return_features, rgb_features=rgb_features)
        flow, sigma = out[0][-1], out[1][-1]
        if self.settings.flip_averaging:
            flows_m, sigmas_m = self.net(image.flip(-1), depth.flip(-1), iterations)[:2]
            flow, sigma = fuse_flows(flow, sigma, mirrored_flow(flows_m[-1]), sigmas_m[-1].flip(-1))
        return flow, sigma, (out[2] if return_features else None)

    @staticmethod
    def render(
        points: torch.Tensor,
        K: torch.Tensor,
        T_init: torch.Tensor,
        image_size: tuple[int, int],
        point_mask: torch.Tensor | None = None,
        intensity: torch.Tensor | None = None,
    ) -> CalibrationTargets:
        """The network's depth input and the points' pixels through ``T_init`` (no ground truth).

        Args:
            points: ``(B, N, 3)`` LiDAR points; K: ``(B, 3, 3)``; T_init: ``(B, 4, 4)``.
            image_size: ``(H, W)``.
            point_mask: ``(B, N)`` bool, False for padding.
            intensity: ``(B, N)`` the points' intensities, or None: the targets give the intensity
                image (built when read) only when given.

        Returns:
            :class:`~dxq_lightning.geometry.CalibrationTargets` rendered with ``T_gt = T_init``:
            its ``visible`` marks the points that own their pixel; its flow is zero.
        """
        T = T_init.float()
        return render_calibration_targets(
            points.float(), K.float(), T, T, *image_size, point_mask=point_mask, intensity=intensity
        )

    def point_weights(self, sigma: torch.Tensor, visible: torch.Tensor, mode: str = "gated") -> torch.Tensor:
        """The pose layer's weights: the one place the uncertainty gate is applied.

        Args:
            sigma: ``(B, N, 2)`` uncertainty at the points.
            visible: ``(B, N)`` bool.
            mode: ``"weighted"`` (training: ``1 / sigma^2``) or ``"gated"`` (inference: the gate,
                or ``1 / sigma^2`` when ``inference_weighting`` is ``"weighted"``).

        Returns:
            ``(B, N)`` or ``(B, N, 2)`` weights (uniform over ``visible`` when ``uncertainty`` is ``"none"``).
        """
        s = self.settings
        if mode == "gated" and s.inference_weighting == "weighted":
            mode = "weighted"
        if s.uncertainty == "none":
            return visible.to(sigma.dtype)
        return weights_from_uncertainty(
            sigma,
            visible,
            mode=mode,
            threshold=s.gate_threshold,
            normalisation=s.gate_normalisation,
            per_axis=s.gate_per_axis and mode == "gated",
        )

    def kept_points(self, sigma: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """``(B, N)`` bool: the points the gate keeps (either component with a per-axis gate)."""
        s = self.settings
        kept = (
            weights_from_uncertainty(
                sigma,
                visible,
                mode="gated",
                threshold=s.gate_threshold,
                normalisation=s.gate_normalisation,
                per_axis=s.gate_per_axis,
            )
            > 0
        )
        return kept.any(-1) if kept.dim() == 3 else kept

    def solve(
        self,
        points: torch.Tensor,
        K: torch.Tensor,
        T_init: torch.Tensor,
        corrected: torch.Tensor,
        sigma: torch.Tensor,
        visible: torch.Tensor,
        mode: str = "gated",
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """The pose from the correspondences: weighted GN (training), gated GN or EPnP (inference).

        Args:
            points: ``(B, N, 3)``; K: ``(B, 3, 3)``; T_init: ``(B, 4, 4)``.
            corrected: ``(B, N, 2)`` flow-corrected pixels; sigma: ``(B, N, 2)``; visible: ``(B, N)``.
            mode: ``"weighted"`` or ``"gated"`` (:meth:`point_weights`); EPnP only at inference.

        Returns:
            ``(T_pred (B, 4, 4), diagnostics, weights)``.
        """
        if mode != "weighted" and self.settings.pose_solver == "epnp_ransac":
            T_pred, info = solve_pnp_ransac(
                points, corrected, visible, K, T_init, reprojection_error=self.settings.ransac_reprojection_px
            )
            diagnostics = {
                "rms_px": torch.full_like(info["inliers"], float("nan"), dtype=torch.float64),
                "effective_points": info["inliers"].double(),
                "ok": info["ok"],
            }
            return T_pred, diagnostics, visible.to(corrected.dtype)
        weights = self.point_weights(sigma, visible, mode)
        T_pred, diagnostics = self.pose_layer(points, corrected, weights, visible, K, T_init)
        return T_pred, diagnostics, weights

    def solve_from_maps(
        self,
        points: torch.Tensor,
        K: torch.Tensor,
        T_init: torch.Tensor,
        targets: CalibrationTargets,
        flow_map: torch.Tensor,
        sigma_map: torch.Tensor,
        mode: str = "gated",
        visible: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """:meth:`solve` from the network's dense ``(B, 2, H, W)`` maps read at the points' pixels.

        Returns:
            ``(T_pred, diagnostics, per_point)`` with ``per_point``: ``flow``, ``sigma``,
            ``corrected`` ``(B, N, 2)``, ``visible`` ``(B, N)`` and ``weights``.
        """
        visible = targets.visible if visible is None else visible
        flow = gather_pixels(flow_map, targets.pixel)  # (B, N, 2)
        sigma = gather_pixels(sigma_map, targets.pixel)
        corrected = targets.uv_init + flow
        T_pred, diagnostics, weights = self.solve(points, K, T_init, corrected, sigma, visible, mode)
        per_point = {"flow": flow, "sigma": sigma, "corrected": corrected, "visible": visible, "weights": weights}
        return T_pred, diagnostics, per_point

    # -- the whole pipeline ------------------------------------------------------------------
    def forward(
        self,
        image: torch.Tensor,
        points: torch.Tensor,
        K: torch.Tensor,
        T_init: torch.Tensor,
        point_mask: torch.Tensor | None = None,
        return_features: bool = False,
        intensity: torch.Tensor | None = None,
    ) -> CalibrationResult:
        """Calibrate a batch of frames.

        Args:
            image: ``(B, 3, H, W)`` camera images in ``[0, 1]``.
            points: ``(B, N, 3)`` LiDAR points (padded).
            K: ``(B, 3, 3)`` intrinsics at the image's size.
            T_init: ``(B, 4, 4)`` the extrinsic to start from.
            point_mask: ``(B, N)`` bool, False for padding.
            return_features: also return round 1's correlation features.
            intensity: ``(B, N)`` the points' intensities (any scale); needed by a network with
                ``lidar_intensity``, ignored by one without.

        Returns:
            A :class:`CalibrationResult`.

        Raises:
            ValueError: the network takes the intensity and none is given.
        """
        intensity = self._needed_intensity(intensity)
        size = tuple(image.shape[-2:])
        targets = self.render(points, K, T_init, size, point_mask, intensity)
        flow_map, sigma_map, features = self.predict(image, self.lidar_input(targets), return_features=True)
        T_pred, diagnostics, first = self.solve_from_maps(points, K, T_init, targets, flow_map, sigma_map)
        T_pred, diagnostics, rounds = self.refine(
            image, points, K, T_pred, diagnostics, point_mask, features[1], intensity=intensity
        )
        kept = self.kept_points(first["sigma"], first["visible"])
        mean_sigma = (first["sigma"].mean(-1) * kept).sum(1) / kept.sum(1).clamp(min=1)
        return CalibrationResult(
            T_pred=T_pred,
            T_init=T_init,
            uv_init=targets.uv_init,
            corrected=first["corrected"],
            flow=first["flow"],
            sigma=first["sigma"],
            visible=first["visible"],
            weights=first["weights"],
            kept=kept,
            kept_points=kept.sum(1),
            mean_sigma_kept=mean_sigma,
            diagnostics=diagnostics,
            flow_map=flow_map,
            sigma_map=sigma_map,
            rounds=rounds,
            features=features if return_features else None,
        )

    def refine(
        self,
        image: torch.Tensor,
        points: torch.Tensor,
        K: torch.Tensor,
        T_pred: torch.Tensor,
        diagnostics: dict[str, torch.Tensor],
        point_mask: torch.Tensor | None = None,
        rgb_features: torch.Tensor | None = None,
        intensity: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], list[torch.Tensor]]:
        """Rounds 2..``refinement_rounds``: re-render through the last estimate, run the network
        (``refinement_iterations`` GRU iterations) and the gated pose layer again from there.

        Args:
            image, points, K, point_mask: as in :meth:`forward`.
            T_pred: ``(B, 4, 4)`` round 1's estimate; diagnostics: its diagnostics.
            rgb_features: ``(B, C, H/8, W/8)`` round 1's RGB features of ``image`` (reused: only the
                depth image changes between rounds), or None to encode the image again.
            intensity: ``(B, N)`` as in :meth:`forward`.

        Returns:
            ``(T_pred, diagnostics)`` of the last round (round 1's when ``refinement_rounds`` is 1)
            and the estimate after every round, round 1's first.
        """
        intensity = self._needed_intensity(intensity)
        rounds = [T_pred]
        dtype = T_pred.dtype
        iterations = self.settings.refinement_iterations
        for _ in range(int(self.settings.refinement_rounds) - 1):
            start = T_pred.to(dtype)
            targets = self.render(points, K, start, tuple(image.shape[-2:]), point_mask, intensity)
            flow_map, sigma_map, _ = self.predict(image, self.lidar_input(targets), rgb_features=rgb_features,
                                                  iterations=iterations)  # fmt: skip
            T_pred, diagnostics, _ = self.solve_from_maps(points, K, start, targets, flow_map, sigma_map)
            rounds.append(T_pred)
        return T_pred, diagnostics, rounds

    def _needed_intensity(self, intensity: torch.Tensor | None) -> torch.Tensor | None:
        """``intensity`` where the network reads it (None where it does not: nothing to render)."""
        if not self.lidar_intensity:
            return None
        if intensity is None:
            raise ValueError(
                "the network was trained with LiDAR intensity (network.lidar_intensity): pass the points' "
                "intensity (B, N) to the calibrator"
            )
        return intensity

    @torch.no_grad()
    def calibrate_batch(self, batch: Mapping[str, Any]) -> CalibrationResult:
        """:meth:`forward` on a :func:`~dxq_lightning.data.dataset.collate_calibration` batch
        (``image``, ``points``, ``point_mask``, ``K``, ``T_init``, and ``intensity`` where the network
        reads it), moved to the calibrator's device."""
        device = self.device
        image, points, K, T_init, mask = (
            batch[k].to(device) for k in ("image", "points", "K", "T_init", "point_mask")
        )
        intensity = batch.get("intensity") if self.lidar_intensity else None
        intensity = None if intensity is None else intensity.to(device)
        return self(image, points, K, T_init, point_mask=mask, intensity=intensity)
