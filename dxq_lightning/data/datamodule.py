"""The LightningDataModule: config blocks -> readers -> CalibrationDataset -> loaders."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import lightning as L
from torch.utils.data import DataLoader, RandomSampler, SequentialSampler

from dxq_lightning.data.augment import PhotometricAugmentation
from dxq_lightning.data.buckets import SizeBucketBatchSampler
from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration, render_batch_targets
from dxq_lightning.data.sizing import check_pixel_budget
from dxq_lightning.data.sources import SourceConfig, build_sources, check_source_config
from dxq_lightning.geometry import axis_ranges

logger = logging.getLogger(__name__)

STAGE_SPLIT = {"train": "train", "val": "test", "test": "test", "predict": "test"}
"""Validation, test and prediction all use fixed perturbations (``split="test"``)."""

MAX_REMOUNT_DEG = 20.0
"""The largest virtual camera turn ``data.remount_deg`` takes, per angle."""

STAGE_BLOCKS = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("predict",)}
"""The data blocks each trainer entry point reads (and whose synthetic caches it writes)."""


class DXQDataModule(L.LightningDataModule):
    """Data for ``dxq fit / validate / test / predict``.

    Each stage has its own :class:`~dxq_lightning.data.sources.SourceConfig`, so a config
    can train on KITTI odometry 01-21, test on 00 with the right camera, or fine-tune on one
    KITTI-360 sequence and test on others. Validation, test and prediction use fixed
    perturbations drawn from ``(test_seed, index)`` or read from ``test_perturbations_csv``.

    Args:
        train, val, test, predict: the frame source of each stage, or a list of sources that are
            read as one (e.g. KITTI odometry and KITTI-360); ``None``: stage unavailable.
        root: dataset root used by every source that does not set its own ``root``
            (so ``--data.root /datasets/kitti`` points a whole config at your copy).
        image_size: network input ``[H, W]``, both divisible by 8 (every image is scaled to cover
            it and centre-cropped). Not used with a ``pixel_budget``.
        pixel_budget: if set, every image is seen whole at its own camera's aspect, scaled to about
            this many pixels (multiples of 8 per side; e.g. 212992 = 256 x 832), and batches group
            images of one size (:class:`~dxq_lightning.data.buckets.SizeBucketBatchSampler`). For
            rigs of many cameras. Under DDP, set ``trainer.use_distributed_sampler`` as usual: the
            batch sampler takes Lightning's distributed sampler.
        max_translation: perturbation half-range per axis in metres (paper: 0.10), or one per
            axis ``[tx, ty, tz]`` (``[0, 0, 0]``: a translation known from CAD is not perturbed).
        max_rotation_deg: perturbation half-range per Euler angle in degrees (paper: 5), or
            ``[roll, pitch, yaw]``.
        residual_fraction: fraction of *training* samples perturbed within the narrower
            ``residual_max_translation`` / ``residual_max_rotation_deg`` instead: the error left
            after a first pass, which ``model.refinement_rounds > 1`` feeds the network again.
        residual_max_translation, residual_max_rotation_deg: those ranges (default: the main ones).
        test_seed: seed of the fixed validation/test perturbations.
        test_perturbations_csv: CSV of test perturbations (overrides ``test_seed`` for ``test``).
        predict_perturbed: if False, ``predict`` starts from each frame's own calibration
            (an own rig: no ground truth, nothing to perturb).
        max_points: cap on LiDAR points per sample (None: all points near the view).
        augment: photometric changes of the *training* images (exposure, colour, gamma, noise,
            blur; never geometry), e.g. ``--data.augment.p 0.8`` or a YAML block; ``None``: off.
            See :class:`~dxq_lightning.data.augment.PhotometricAugmentation`.
        remount_deg: turn the camera of every *training* frame virtually by a random rotation within
            this half-range (degrees, one value or ``[roll, pitch, yaw]``; at most
            :data:`MAX_REMOUNT_DEG`; 0: off): the image warped by the rotation's homography, the
            ground truth turned with it, so that real frames of one rig teach many mounts
            (:mod:`~dxq_lightning.data.remount`).
        batch_size: samples per device and step.
        num_workers: DataLoader worker processes.
    """

    def __init__(
        self,
        train: SourceConfig | list[SourceConfig] | None = None,
        val: SourceConfig | list[SourceConfig] | None = None,
        test: SourceConfig | list[SourceConfig] | None = None,
        predict: SourceConfig | list[SourceConfig] | None = None,
        root: str | None = None,
        image_size: tuple[int, int] = (256, 832),
        pixel_budget: int | None = None,
        max_translation: float | list[float] = 0.10,
        max_rotation_deg: float | list[float] = 5.0,
        residual_fraction: float = 0.0,
        residual_max_translation: float | list[float] | None = None,
        residual_max_rotation_deg: float | list[float] | None = None,
        test_seed: int = 0,
        test_perturbations_csv: str | None = None,
        predict_perturbed: bool = True,
        max_points: int | None = None,
        augment: PhotometricAugmentation | None = None,
        remount_deg: float | list[float] = 0.0,
        batch_size: int = 8,
        num_workers: int = 4,
    ) -> None:
        super().__init__()
        H, W = (int(v) for v in image_size)
        if H <= 0 or W <= 0 or H % 8 or W % 8:
            raise ValueError(
                f"data.image_size: both sides must be positive multiples of 8, got {list(image_size)}"
            )
        if batch_size < 1:
            raise ValueError(f"data.batch_size: must be >= 1, got {batch_size}")
        if num_workers < 0:
            raise ValueError(f"data.num_workers: must be >= 0, got {num_workers}")
        self.configs: dict[str, list[SourceConfig] | None] = {}
        for stage, block in {"train": train, "val": val, "test": test, "predict": predict}.items():
            if block is None:
                self.configs[stage] = None
                continue
            blocks = [block] if isinstance(block, SourceConfig) else list(block)
            blocks = [
                replace(c, root=root) if c.root is None and c.kind != "synthetic" else c for c in blocks
            ]
            for i, cfg in enumerate(blocks):
                check_source_config(cfg, f"data.{stage}" if len(blocks) == 1 else f"data.{stage}[{i}]")
            self.configs[stage] = blocks
        if test_perturbations_csv is not None and not Path(test_perturbations_csv).is_file():
            raise ValueError(f"data.test_perturbations_csv: file does not exist: {test_perturbations_csv}")
        self.image_size = (H, W)
        self.pixel_budget = None if pixel_budget is None else check_pixel_budget(pixel_budget, "data.pixel_budget")
        self.max_translation = axis_ranges(max_translation, "data.max_translation")
        self.max_rotation_deg = axis_ranges(max_rotation_deg, "data.max_rotation_deg")
        if not 0.0 <= residual_fraction <= 1.0:
            raise ValueError(f"data.residual_fraction: must be in [0, 1], got {residual_fraction}")
        self.residual_fraction = float(residual_fraction)
        self.remount_deg = axis_ranges(remount_deg, "data.remount_deg")
        if max(self.remount_deg) > MAX_REMOUNT_DEG:
            raise ValueError(
                f"data.remount_deg: at most {MAX_REMOUNT_DEG:g} degrees per angle (beyond it most of the "
                f"turned image is black), got {remount_deg!r}"
            )
        self.residual_max_translation = axis_ranges(
            self.max_translation if residual_max_translation is None else residual_max_translation,
            "data.residual_max_translation",
        )
        self.residual_max_rotation_deg = axis_ranges(
            self.max_rotation_deg if residual_max_rotation_deg is None else residual_max_rotation_deg,
            "data.residual_max_rotation_deg",
        )
        self.test_seed = test_seed
        self.test_perturbations_csv = test_perturbations_csv
        self.predict_perturbed = predict_perturbed
        self.max_points = max_points
        self.batch_size = batch_size
        self.num_workers = num_workers
        self._augmenter = augment.build() if augment is not None else None
        self.datasets: dict[str, CalibrationDataset] = {}

    def prepare_data(self) -> None:
        # Synthetic caches are written here, once, on the main process; only those of the blocks
        # this run reads (`dxq test` does not write the training scenes).
        for name in self._blocks_for(self._trainer_stage()):
            for cfg in self.configs[name] or []:
                if cfg.kind == "synthetic" and cfg.root is not None:
                    build_sources(cfg)

    def setup(self, stage: str | None = None) -> None:
        for name in self._blocks_for(stage):
            if name not in self.datasets and self.configs[name] is not None:
                self.datasets[name] = self._make_dataset(name)

    def _blocks_for(self, stage: str | None) -> tuple[str, ...]:
        """The data blocks a trainer stage reads; every block when the stage is unknown."""
        return STAGE_BLOCKS.get(stage or "", tuple(self.configs))

    def _trainer_stage(self) -> str | None:
        """``fit`` / ``validate`` / ``test`` / ``predict`` while a Trainer runs this module, else None."""
        if self.trainer is None or self.trainer.state.fn is None:
            return None
        return self.trainer.state.fn.value

    def _make_dataset(self, name: str) -> CalibrationDataset:
        source = build_sources(self.configs[name])
        perturb = name != "predict" or self.predict_perturbed
        return CalibrationDataset(
            source,
            image_size=self.image_size,
            pixel_budget=self.pixel_budget,
            max_translation=self.max_translation if perturb else 0.0,
            max_rotation_deg=self.max_rotation_deg if perturb else 0.0,
            split=STAGE_SPLIT[name],
            seed=self.test_seed,
            perturbations_csv=self.test_perturbations_csv if name == "test" else None,
            max_points=self.max_points,
            residual_fraction=self.residual_fraction if name == "train" else 0.0,
            remount_deg=self.remount_deg if name == "train" else 0.0,
            residual_max_translation=self.residual_max_translation,
            residual_max_rotation_deg=self.residual_max_rotation_deg,
        )

    def dataset(self, name: str) -> CalibrationDataset:
        """The dataset of a stage (``train``, ``val``, ``test``, ``predict``), built on demand."""
        if name not in self.datasets:
            if self.configs.get(name) is None:
                raise ValueError(f"data.{name}: no source configured for this stage")
            self.datasets[name] = self._make_dataset(name)
        return self.datasets[name]

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        dataset = self.dataset(name)
        common = {"num_workers": self.num_workers, "collate_fn": collate_calibration,
                  "persistent_workers": self.num_workers > 0}
        if self.pixel_budget is None:
            return DataLoader(dataset, batch_size=self.batch_size, shuffle=shuffle, **common)
        # images of many aspects: one size per batch
        order = RandomSampler(dataset) if shuffle else SequentialSampler(dataset)
        batches = SizeBucketBatchSampler(order, self.batch_size, drop_last=False, sizes=dataset.sizes())
        return DataLoader(dataset, batch_sampler=batches, **common)

    def on_after_batch_transfer(self, batch: dict[str, Any], dataloader_idx: int) -> dict[str, Any]:
        # Depth image and ground-truth flow are rendered here, on the device and batched; the
        # module has no batch hook of its own (Lightning warns when both could apply).
        if self._augmenter is not None and self.trainer is not None and self.trainer.training:
            # after the transfer, so it runs batched on the device; the targets depend on the
            # image's size only, so the order does not matter
            batch = {**batch, "image": self._augmenter(batch["image"])}
        return render_batch_targets(batch)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("predict", shuffle=False)
