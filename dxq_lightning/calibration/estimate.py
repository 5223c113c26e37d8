"""Per-frame extrinsic estimates from a trained DXQ-Net: model loading and the frame loop.

Each frame goes through the project's own machinery, unchanged: a
:class:`~dxq_lightning.data.dataset.CalibrationDataset` with no perturbation (the frame's
``T_cam_lidar`` *is* the extrinsic to start from) resizes it to the network size,
:func:`~dxq_lightning.data.dataset.collate_calibration` batches it,
:func:`~dxq_lightning.data.dataset.render_batch_targets` renders the depth image through the starting
extrinsic and :class:`~dxq_lightning.model.DXQCalibrator` runs the network and the gated pose layer.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from dxq_lightning.model.checkpoint import read_checkpoint, run_data_config
from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration, points_in_image
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.sizing import check_pixel_budget
from dxq_lightning.geometry import project_points
from dxq_lightning.model.calibrator import CalibrationResult, DXQCalibrator

logger = logging.getLogger(__name__)

StartFn = Callable[[int, Frame], np.ndarray]
"""``start(index, frame) -> (4, 4)``: the extrinsic a frame starts from (``frame`` as the source reads it)."""


def load_model(
    path: str | Path, device: str | torch.device = "cpu", **overrides: Any
) -> tuple[DXQCalibrator, dict[str, Any]]:
    """Load a DXQ-Net checkpoint for inference (``torch.load(weights_only=True)``, no Lightning).

    Args:
        path: the ``.ckpt`` file.
        device: where to put the calibrator.
        **overrides: inference settings replacing the checkpoint's (:class:`~dxq_lightning.model.CalibratorSettings`).

    Returns:
        ``(calibrator in eval mode on device, checkpoint dict)``.

    Raises:
        ValueError: naming the file, when it is missing, unreadable or not a DXQ-Net checkpoint.
    """
    checkpoint = read_checkpoint(path)
    calibrator = DXQCalibrator.from_checkpoint_dict(checkpoint, path, **overrides)
    return calibrator.to(device).eval(), checkpoint


def training_data_setting(checkpoint: dict[str, Any], path: str | Path, key: str) -> Any:
    """``data.<key>`` of the model's training run: from the checkpoint's ``datamodule_hyper_parameters``,
    else from the ``config.yaml`` LightningCLI saved in the run folder; ``None`` where neither says."""
    value = (checkpoint.get("datamodule_hyper_parameters") or {}).get(key)
    return run_data_config(path).get(key) if value is None else value


def training_image_size(checkpoint: dict[str, Any], path: str | Path) -> tuple[int, int] | None:
    """The ``data.image_size`` the model was trained at, if the checkpoint or its run says.

    Looks at the checkpoint's ``datamodule_hyper_parameters`` and then at the ``config.yaml``
    LightningCLI saves in the run folder (next to the checkpoint or one folder up, e.g.
    ``lightning_logs/version_0/{config.yaml, checkpoints/last.ckpt}``).
    """
    size = training_data_setting(checkpoint, path, "image_size")
    try:
        H, W = (int(v) for v in size)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        return None
    return H, W


def training_pixel_budget(checkpoint: dict[str, Any], path: str | Path) -> int | None:
    """The ``data.pixel_budget`` the model was trained with (whole images at their own aspect), if any.

    Read like :func:`training_image_size`; ``None`` for a model trained at one fixed size.
    """
    budget = training_data_setting(checkpoint, path, "pixel_budget")
    return None if budget is None else check_pixel_budget(budget, f"{path}: data.pixel_budget")


@dataclass
class FrameEstimate:
    """One frame's result.

    Attributes:
        index: position in the source.
        frame_id: the source's id of the frame.
        file: what to show a person for this frame (the scan file of a rig folder, else the id).
        T_source: ``(4, 4)`` the frame's own calibration as the source read it (the
            ground truth for KITTI data), or None when the frame could not be read.
        T_start: ``(4, 4)`` the extrinsic the frame started from, or None.
        T_pred: ``(4, 4)`` the model's estimate, or None when skipped.
        T_first_pass: ``(4, 4)`` the estimate after the model's first pass (before its refinement
            passes), or None; what the image-swap check compares against.
        mean_sigma_px: mean uncertainty (sigma, pixels at the network size) of the kept points.
        rms_px: weighted reprojection RMS of the pose layer at ``T_pred``, pixels.
        kept_points: points kept by the uncertainty gate.
        ok: the pose layer's success flag.
        skipped: why the frame was skipped (None when it was processed).
        constant_intensity: the model reads the LiDAR intensity and this frame's is the same at every
            point (a scan without intensities): an input the model never saw in training.
    """

    index: int
    frame_id: str
    file: str
    T_source: np.ndarray | None = None
    T_start: np.ndarray | None = None
    T_pred: np.ndarray | None = None
    T_first_pass: np.ndarray | None = None
    mean_sigma_px: float = float("nan")
    rms_px: float = float("nan")
    kept_points: int = 0
    ok: bool = False
    skipped: str | None = None
    constant_intensity: bool = False


def frame_file(source: Sequence[Frame], index: int) -> str:
    """The scan file of a frame when the source knows it (a rig folder), else its frame id."""
    paths = getattr(source, "paths", None)
    if callable(paths):
        return str(paths(index)[1])
    ids = getattr(source, "frame_ids", None)
    return str(ids[index]) if ids is not None else str(index)


def _frame_id(source: Sequence[Frame], index: int) -> str:
    ids = getattr(source, "frame_ids", None)
    return str(ids[index]) if ids is not None else str(index)


def prepare_sample(
    source: Sequence[Frame],
    index: int,
    start: StartFn,
    image_size: tuple[int, int],
    min_points: int,
    max_points: int | None,
) -> tuple[dict[str, Any] | None, FrameEstimate]:
    """Read frame ``index``, set its starting extrinsic and make a network sample.

    Returns:
        ``(sample or None, estimate)``; a frame that cannot be read or has fewer than
        ``min_points`` points in view under its starting extrinsic gives ``None`` and an
        estimate whose ``skipped`` says why, naming the file.
    """
    estimate = FrameEstimate(index=index, frame_id=_frame_id(source, index), file=frame_file(source, index))
    try:
        frame = source[index]
    except (DataError, ValueError) as err:
        estimate.skipped = f"unreadable: {err}"
        return None, estimate
    estimate.T_source = frame.T_cam_lidar.copy()
    T_start = np.asarray(start(index, frame), dtype=np.float64)
    estimate.T_start = T_start
    in_view = points_in_image(frame.points[:, :3].astype(np.float64), T_start, frame.K, frame.image_size)
    if in_view < min_points:
        estimate.skipped = (
            f"{estimate.file}: only {in_view} LiDAR point(s) land inside the image under the starting "
            f"extrinsic (need {min_points}); no points in view, frame skipped"
        )
        return None, estimate
    dataset = CalibrationDataset(
        [dataclasses.replace(frame, T_cam_lidar=T_start)],
        image_size=image_size,
        max_translation=0.0,
        max_rotation_deg=0.0,
        split="test",
        max_points=max_points,
        min_points=min_points,
    )
    try:
        sample = dataset[0]
    except DataError:
        estimate.skipped = (
            f"{estimate.file}: fewer than {min_points} LiDAR points left in view after resizing to "
            f"{image_size[0]}x{image_size[1]}; frame skipped"
        )
        return None, estimate
    sample["index"] = index
    return sample, estimate


def is_constant(values: torch.Tensor) -> bool:
    """Whether ``(N,)`` values are all the same (or none): a scan with no intensity reads as all 0."""
    return values.numel() == 0 or bool(values.min() == values.max())


@torch.no_grad()
def run_batch(calibrator: DXQCalibrator, samples: list[dict[str, Any]]) -> CalibrationResult:
    """The calibrator on samples of :func:`prepare_sample`: collated, on its device, every round."""
    return calibrator.calibrate_batch(collate_calibration(samples))


def estimate_frames(
    calibrator: DXQCalibrator,
    source: Sequence[Frame],
    indices: Sequence[int],
    start: StartFn,
    image_size: tuple[int, int],
    batch_size: int = 4,
    min_points: int = 500,
    max_points: int | None = None,
    progress: bool = True,
    description: str = "frames",
) -> list[FrameEstimate]:
    """Run the model and the gated pose layer on every frame in ``indices``.

    Frames that cannot be used are skipped (``FrameEstimate.skipped`` says why, naming the
    file); the others are processed in batches of ``batch_size``.

    Returns:
        One :class:`FrameEstimate` per index, in the order of ``indices``.
    """
    results: list[FrameEstimate] = []
    pending: list[tuple[dict[str, Any], FrameEstimate]] = []

    def flush() -> None:
        if not pending:
            return
        out = run_batch(calibrator, [s for s, _ in pending])
        for b, (_, est) in enumerate(pending):
            est.T_pred = out.T_pred[b].detach().double().cpu().numpy()
            est.T_first_pass = out.rounds[0][b].detach().double().cpu().numpy()
            est.mean_sigma_px = float(out.mean_sigma_kept[b])
            est.rms_px = float(out.diagnostics["rms_px"][b])
            est.kept_points = int(out.kept_points[b])
            est.ok = bool(out.diagnostics["ok"][b])
        pending.clear()

    with tqdm(total=len(indices), desc=description, unit="frame", disable=not progress, leave=False) as bar:
        for index in indices:
            sample, est = prepare_sample(source, index, start, image_size, min_points, max_points)
            results.append(est)
            if sample is not None and getattr(calibrator, "lidar_intensity", False):
                est.constant_intensity = is_constant(sample["intensity"])
            if sample is None:
                logger.info("%s", est.skipped)  # the caller reports est.skipped
            else:
                pending.append((sample, est))
                if len(pending) >= batch_size:
                    flush()
                    bar.update(batch_size)
        remaining = len(indices) - bar.n
        flush()
        bar.update(remaining)
    return results


@torch.no_grad()
def frame_views(
    calibrator: DXQCalibrator, sample: dict[str, Any], T_after: np.ndarray, T_truth: np.ndarray | None
) -> dict[str, np.ndarray]:
    """What the report draws for one frame (all at the network size).

    Everything drawn is of the network's first pass (the start's depth image and its flow and sigma),
    so the refinement passes are not run: the same numbers at a fraction of the cost.

    Args:
        sample: a sample from :func:`prepare_sample` (starting at the initial extrinsic).
        T_after: ``(4, 4)`` the calibrated extrinsic.
        T_truth: ``(4, 4)`` the ground truth, or None.

    Returns:
        ``image (H, W, 3) uint8``, ``uv_before``/``uv_after``[/``uv_truth``] ``(N, 2)``,
        ``inverse_depth (N,)`` under ``T_after``, ``sigma (N,)`` per-point uncertainty,
        ``visible (N,)`` and ``kept (N,)`` bool, and ``sigma_map (H, W)``.
    """
    batch = collate_calibration([sample])
    result = calibrator.with_settings(refinement_rounds=1).calibrate_batch(batch)
    device = result.T_pred.device
    points, K = batch["points"][:1].double().to(device), batch["K"][:1].double().to(device)

    def project(T: np.ndarray) -> np.ndarray:
        uv, _, _ = project_points(
            points, torch.as_tensor(T, dtype=torch.float64, device=points.device)[None], K
        )
        return uv[0].cpu().numpy()

    cam = points[0] @ torch.as_tensor(T_after[:3, :3], device=points.device).T + torch.as_tensor(
        T_after[:3, 3], device=points.device
    )
    views = {
        "image": (batch["image"][0].permute(1, 2, 0).cpu().float().numpy() * 255).round().astype(np.uint8),
        "uv_before": result.uv_init[0].double().cpu().numpy(),
        "uv_after": project(T_after),
        "inverse_depth": (1.0 / cam[:, 2].clamp(min=0.1)).cpu().numpy(),
        "sigma": result.sigma[0].mean(-1).double().cpu().numpy(),
        "visible": result.visible[0].cpu().numpy(),
        "kept": result.kept[0].cpu().numpy(),
        "sigma_map": result.sigma_map[0].mean(0).double().cpu().numpy(),
        "in_front": (cam[:, 2] > 0.1).cpu().numpy(),
    }
    if T_truth is not None:
        views["uv_truth"] = project(T_truth)
    return views


__all__ = [
    "FrameEstimate",
    "estimate_frames",
    "frame_file",
    "frame_views",
    "load_model",
    "prepare_sample",
    "run_batch",
    "training_image_size",
    "training_pixel_budget",
]
