"""Frames -> training/test samples: resize with K (data/sizing.py), perturb the extrinsic, keep points sparse.

The sample keeps the scan as points; the sparse depth image and the ground-truth flow are
rendered later, batched on the device, at the network resolution with the adjusted K
(never by resizing a rendered depth image, docs/design.md §3).
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.remount import random_camera_rotation, remount
from dxq_lightning.data.sizing import check_pixel_budget, frame_image_size, network_image_size, resize_to_cover
from dxq_lightning.geometry import (
    AxisRange,
    axis_ranges,
    inverse_transform,
    matrix_to_euler,
    perturbation_from_parameters,
    render_calibration_targets,
    scale_unit_parameters,
)

logger = logging.getLogger(__name__)

PERTURBATION_COLUMNS = ("frame_id", "tx_m", "ty_m", "tz_m", "roll_deg", "pitch_deg", "yaw_deg")
"""Header of the test-perturbation CSV (``dT`` such that ``T_gt = T_init @ dT``)."""


def points_near_view(
    points: np.ndarray, T_cam_lidar: np.ndarray, K: np.ndarray, size: tuple[int, int], margin: float
) -> np.ndarray:
    """Mask of points in front of the camera that project within the image grown by ``margin``.

    A perturbed extrinsic moves points by at most a few degrees, so points far outside the
    true view can never enter the miscalibrated one; dropping them keeps batches small.

    Args:
        points: ``(N, 3)`` LiDAR points.
        T_cam_lidar: ``(4, 4)``.
        K: ``(3, 3)``.
        size: ``(H, W)``.
        margin: fraction of the image size added on every side.

    Returns:
        ``(N,)`` bool.
    """
    H, W = size
    cam = points @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    z = cam[:, 2]
    front = z > 0.5
    z_safe = np.where(front, z, 1.0)
    u = K[0, 0] * cam[:, 0] / z_safe + K[0, 1] * cam[:, 1] / z_safe + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z_safe + K[1, 2]
    mu, mv = margin * W, margin * H
    return front & (u >= -mu) & (u < W + mu) & (v >= -mv) & (v < H + mv)


def points_in_image(points: np.ndarray, T_cam_lidar: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> int:
    """Number of points that land inside the ``(H, W)`` image under ``T_cam_lidar``."""
    return int(points_near_view(points, T_cam_lidar, K, size, margin=0.0).sum())


class CalibrationDataset(torch.utils.data.Dataset):
    """Samples for training and evaluating calibration networks.

    Each item is a dict:

    - ``image`` ``(3, H, W)`` float32 RGB in ``[0, 1]`` at the network size,
    - ``points`` ``(N, 3)`` float32 LiDAR points near the camera view, ``intensity`` ``(N,)``,
    - ``point_mask`` ``(N,)`` bool (all True here; :func:`collate_calibration` pads),
    - ``K`` ``(3, 3)`` float64 adjusted for the resize and crop,
    - ``T_gt``, ``T_init``, ``dT`` ``(4, 4)`` float64 with ``T_init = T_gt @ inv(dT)``,
    - ``frame_id`` str, ``index`` int.

    Perturbations: in the ``"train"`` split a fresh ``dT`` on every access (from torch's
    global RNG, which PyTorch seeds per worker); in the ``"test"`` split a fixed ``dT`` per
    ``(seed, index)`` from ``numpy.random.default_rng([seed, index])``, identical on every
    machine and for any number of workers, or read from ``perturbations_csv`` (matched by
    ``frame_id``). :meth:`export_perturbations` writes that CSV.

    Frames that cannot be read, or with fewer than ``min_points`` points inside the image
    under ``T_gt``, raise a :class:`DataError` in the test split (a test set must be exactly
    what it claims) and are replaced by the next usable frame, with a logged warning, in the
    train split (one bad frame must not stop a long run).

    Args:
        source: a sequence of :class:`Frame` (any reader, or synthetic scenes).
        image_size: network input ``(H, W)``; both must be divisible by 8. Not used with a
            ``pixel_budget``.
        pixel_budget: if set, every frame's network input keeps its own camera's aspect at about
            this many pixels (:func:`~dxq_lightning.data.sizing.network_image_size`) instead of
            being cropped to ``image_size``; :meth:`size_of` gives each index's size, by which
            :class:`~dxq_lightning.data.buckets.SizeBucketBatchSampler` batches.
        max_translation: perturbation half-range per axis, metres: one value or ``[tx, ty, tz]``.
        max_rotation_deg: perturbation half-range per Euler angle, degrees: one value or
            ``[roll, pitch, yaw]``.
        residual_fraction: in the ``"train"`` split, the fraction of samples whose perturbation is
            drawn from the narrower ``residual_max_*`` ranges instead: the error a first pass
            leaves, which a model evaluated with ``refinement_rounds > 1`` sees in its later rounds.
        residual_max_translation, residual_max_rotation_deg: those ranges (default: the main ones).
        split: ``"train"`` or ``"test"``.
        seed: seed of the fixed test perturbations.
        perturbations_csv: optional CSV of test perturbations (columns :data:`PERTURBATION_COLUMNS`).
        max_points: optional cap on points per sample (random subset; fixed per index in test).
        view_margin: points projecting this fraction outside the image are dropped.
        min_points: minimum number of points inside the image for a usable frame.
        remount_deg: in the ``"train"`` split, turn every frame's camera virtually by a random
            rotation, uniform per angle within this half-range (degrees: one value or ``[roll, pitch,
            yaw]``; 0, the default: off): the image is warped by the rotation's exact homography and
            ``T_gt`` turned with it (:mod:`~dxq_lightning.data.remount`), so that the frames of one rig
            show many mounts.
    """

    def __init__(
        self,
        source: Sequence[Frame],
        image_size: tuple[int, int] = (256, 832),
        max_translation: AxisRange = 0.10,
        max_rotation_deg: AxisRange = 5.0,
        split: str = "train",
        seed: int = 0,
        perturbations_csv: str | Path | None = None,
        max_points: int | None = None,
        view_margin: float = 0.25,
        min_points: int = 500,
        residual_fraction: float = 0.0,
        residual_max_translation: AxisRange | None = None,
        residual_max_rotation_deg: AxisRange | None = None,
        pixel_budget: int | None = None,
        remount_deg: AxisRange = 0.0,
    ) -> None:
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        H, W = (int(s) for s in image_size)
        if H <= 0 or W <= 0 or H % 8 or W % 8:
            raise ValueError(f"image_size must be positive and divisible by 8, got {tuple(image_size)}")
        if max_points is not None and max_points < 1:
            raise ValueError(f"max_points must be >= 1 or None, got {max_points}")
        if not 0.0 <= residual_fraction <= 1.0:
            raise ValueError(f"residual_fraction must be in [0, 1], got {residual_fraction}")
        self.source = source
        self.image_size = (H, W)
        self.pixel_budget = None if pixel_budget is None else check_pixel_budget(pixel_budget, "pixel_budget")
        self._sizes: dict[int, tuple[int, int]] = {}
        self.max_translation = axis_ranges(max_translation, "max_translation")
        self.max_rotation_deg = axis_ranges(max_rotation_deg, "max_rotation_deg")
        self.residual_fraction = float(residual_fraction)
        self.residual_max_translation = axis_ranges(
            self.max_translation if residual_max_translation is None else residual_max_translation,
            "residual_max_translation",
        )
        self.residual_max_rotation_deg = axis_ranges(
            self.max_rotation_deg if residual_max_rotation_deg is None else residual_max_rotation_deg,
            "residual_max_rotation_deg",
        )
        self.split = split
        self.seed = int(seed)
        self.remount_deg = axis_ranges(remount_deg, "remount_deg")
        self.max_points = max_points
        self.view_margin = float(view_margin)
        self.min_points = int(min_points)
        self._csv_params: dict[str, np.ndarray] | None = None
        if perturbations_csv is not None:
            self._csv_params = read_perturbations_csv(perturbations_csv)
            self._check_csv_covers_source(Path(perturbations_csv))

    def __len__(self) -> int:
        return len(self.source)

    # -- perturbations ------------------------------------------------------------------
    def perturbation_parameters(self, index: int) -> np.ndarray:
        """``(6,)`` ``[tx, ty, tz (m), roll, pitch, yaw (deg)]`` of the test perturbation of ``index``."""
        if self._csv_params is not None:
            return self._csv_params[self._frame_id(index)]
        unit = np.random.default_rng([self.seed, index]).uniform(-1.0, 1.0, size=6)
        return scale_unit_parameters(
            torch.from_numpy(unit)[None], self.max_translation, self.max_rotation_deg
        )[0].numpy()

    def export_perturbations(self, path: str | Path) -> Path:
        """Write the fixed test perturbations of every frame to ``path`` (CSV) and return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(PERTURBATION_COLUMNS)
            for i in range(len(self)):
                writer.writerow(
                    [self._frame_id(i)] + [repr(float(v)) for v in self.perturbation_parameters(i)]
                )
        return path

    def _sample_dT(self, index: int) -> torch.Tensor:
        if self.split == "test":
            params = torch.from_numpy(np.asarray(self.perturbation_parameters(index), dtype=np.float64))
        else:
            unit = torch.rand(6, dtype=torch.float64) * 2.0 - 1.0
            ranges = (self.max_translation, self.max_rotation_deg)
            if self.residual_fraction and torch.rand(()).item() < self.residual_fraction:
                ranges = (self.residual_max_translation, self.residual_max_rotation_deg)
            params = scale_unit_parameters(unit[None], *ranges)[0]
        return perturbation_from_parameters(params[None])[0]

    # -- sizes ----------------------------------------------------------------------------
    def size_of(self, index: int) -> tuple[int, int]:
        """The network input ``(H, W)`` of ``index``: ``image_size``, or its camera's aspect at ``pixel_budget``."""
        if self.pixel_budget is None:
            return self.image_size
        if index not in self._sizes:
            self._sizes[index] = network_image_size(*frame_image_size(self.source, index), self.pixel_budget)
        return self._sizes[index]

    def sizes(self) -> list[tuple[int, int]]:
        """:meth:`size_of` of every index (read once; cheap for synthetic scenes and PNG files)."""
        return [self.size_of(i) for i in range(len(self))]

    # -- items ----------------------------------------------------------------------------
    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} frames")
        for attempt in range(len(self)):
            position = (index + attempt) % len(self)
            try:
                frame = self.source[position]
            except DataError as err:
                if self.split == "test":
                    raise
                logger.warning("skipping unreadable training frame %d: %s", position, err)
                continue
            size = self.size_of(index)
            if self.pixel_budget is not None and network_image_size(*frame.image_size, self.pixel_budget) != size:
                continue  # a stand-in for an unusable training frame must fit the same batch
            sample = self._make_sample(frame, index, size)
            if sample is not None:
                if attempt:
                    logger.warning("training frame %d replaced by %s", index, frame.frame_id)
                return sample
            if self.split == "test":
                raise DataError(
                    frame.frame_id,
                    f"fewer than {self.min_points} LiDAR points land inside the image with the "
                    "ground-truth calibration; remove the frame from the test set or check its calibration",
                )
            logger.warning(
                "training frame %s has fewer than %d points in view", frame.frame_id, self.min_points
            )
        raise DataError(
            str(getattr(self.source, "root", "source")), "no frame is readable with enough points in view"
        )

    def _make_sample(self, frame: Frame, index: int, size: tuple[int, int]) -> dict[str, Any] | None:
        image, K = resize_to_cover(frame.image, frame.K, size)
        T_gt = frame.T_cam_lidar
        if self.split == "train" and any(self.remount_deg):
            image, T_gt = remount(image, K, T_gt, random_camera_rotation(self.remount_deg))
        xyz = frame.points[:, :3].astype(np.float64)
        if points_in_image(xyz, T_gt, K, size) < self.min_points:
            return None
        keep = np.flatnonzero(points_near_view(xyz, T_gt, K, size, self.view_margin))
        if self.max_points is not None and len(keep) > self.max_points:
            rng = np.random.default_rng([self.seed, index, 1]) if self.split == "test" else None
            chosen = (
                rng.choice(len(keep), self.max_points, replace=False)
                if rng is not None
                else torch.randperm(len(keep))[: self.max_points].numpy()
            )
            keep = keep[np.sort(chosen)]
        dT = self._sample_dT(index)
        T_gt_t = torch.from_numpy(T_gt)
        points = torch.from_numpy(frame.points[keep, :3].copy())
        return {
            "image": torch.from_numpy(image).permute(2, 0, 1).float().div_(255.0),
            "points": points,
            "intensity": torch.from_numpy(frame.points[keep, 3].copy()),
            "point_mask": torch.ones(len(keep), dtype=torch.bool),
            "K": torch.from_numpy(K),
            "T_gt": T_gt_t,
            "T_init": T_gt_t @ inverse_transform(dT[None])[0],
            "dT": dT,
            "frame_id": frame.frame_id,
            "index": index,
        }

    def _frame_id(self, index: int) -> str:
        ids = getattr(self.source, "frame_ids", None)
        return ids[index] if ids is not None else self.source[index].frame_id

    def _check_csv_covers_source(self, path: Path) -> None:
        assert self._csv_params is not None
        missing = [self._frame_id(i) for i in range(len(self)) if self._frame_id(i) not in self._csv_params]
        if missing:
            shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
            raise DataError(path, f"no perturbation for {len(missing)} frame(s) of the dataset: {shown}")


def read_perturbations_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a test-perturbation CSV into ``{frame_id: (6,) parameters}``.

    Raises:
        DataError: the file is missing, lacks a column, or holds a non-numeric value.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "perturbation CSV not found")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in PERTURBATION_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise DataError(path, f"missing column(s) {missing}; expected {list(PERTURBATION_COLUMNS)}")
        params: dict[str, np.ndarray] = {}
        for line, row in enumerate(reader, start=2):
            try:
                params[row["frame_id"]] = np.array([float(row[c]) for c in PERTURBATION_COLUMNS[1:]])
            except ValueError as err:
                raise DataError(path, f"line {line}: {err}") from None
    return params


def perturbation_parameters_of(dT: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`~dxq_lightning.geometry.perturbation_from_parameters`.

    Args:
        dT: ``(B, 4, 4)``.

    Returns:
        ``(B, 6)`` as ``[tx, ty, tz (m), roll, pitch, yaw (deg)]``.
    """
    return torch.cat([dT[:, :3, 3], torch.rad2deg(matrix_to_euler(dT[:, :3, :3]))], dim=-1)


def collate_calibration(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch samples whose scans have different sizes: pad points with zeros and a False mask.

    Returns:
        The same keys as a sample, batched: ``points`` ``(B, N_max, 3)``, ``intensity`` and
        ``point_mask`` ``(B, N_max)``; tensors stacked; ``frame_id`` a list; ``index`` a tensor.
    """
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    n_max = max(s["points"].shape[0] for s in samples)
    B = len(samples)
    points = torch.zeros(B, n_max, 3, dtype=samples[0]["points"].dtype)
    intensity = torch.zeros(B, n_max, dtype=samples[0]["intensity"].dtype)
    mask = torch.zeros(B, n_max, dtype=torch.bool)
    for b, s in enumerate(samples):
        n = s["points"].shape[0]
        points[b, :n], intensity[b, :n], mask[b, :n] = s["points"], s["intensity"], s["point_mask"]
    batch: dict[str, Any] = {"points": points, "intensity": intensity, "point_mask": mask}
    for key in ("image", "K", "T_gt", "T_init", "dT"):
        batch[key] = torch.stack([s[key] for s in samples])
    batch["frame_id"] = [s["frame_id"] for s in samples]
    batch["index"] = torch.tensor([s["index"] for s in samples])
    return batch


def render_batch_targets(batch: dict[str, Any]) -> dict[str, Any]:
    """Add ``batch["targets"]``: the depth image through ``T_init`` and the ground-truth flow.

    Rendered batched, on the device the batch is on (the datamodule calls this after the
    transfer), at the image's resolution.

    Args:
        batch: a :func:`collate_calibration` batch: ``image`` ``(B, 3, H, W)``, ``points``
            ``(B, N, 3)``, ``point_mask`` ``(B, N)``, ``K`` ``(B, 3, 3)``, ``T_gt`` and
            ``T_init`` ``(B, 4, 4)``; ``intensity`` ``(B, N)`` where present (the targets then give
            the intensity image a network with ``lidar_intensity`` reads, built when read).

    Returns:
        ``batch`` itself with ``"targets"``, a
        :class:`~dxq_lightning.geometry.CalibrationTargets` of float32 tensors.
    """
    H, W = batch["image"].shape[-2:]
    batch["targets"] = render_calibration_targets(
        batch["points"].float(),
        batch["K"].float(),
        batch["T_gt"].float(),
        batch["T_init"].float(),
        H,
        W,
        point_mask=batch["point_mask"],
        intensity=batch.get("intensity"),
    )
    return batch
