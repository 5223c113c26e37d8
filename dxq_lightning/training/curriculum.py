"""A curriculum over the training perturbations: from an easy range to the configured one."""

from __future__ import annotations

import logging

import lightning as L

from dxq_lightning.geometry import AxisRange, axis_ranges

logger = logging.getLogger(__name__)


def interpolate_ranges(
    start: tuple[float, ...], end: tuple[float, ...], fraction: float
) -> tuple[float, float, float]:
    """Per-axis ranges ``start + fraction * (end - start)``, ``fraction`` clipped to ``[0, 1]``."""
    f = min(max(float(fraction), 0.0), 1.0)
    a, b, c = (s + f * (e - s) for s, e in zip(start, end))
    return a, b, c


class PerturbationSchedule(L.Callback):
    """Widen the training perturbations linearly from ``start_*`` to the data's own ranges.

    At step ``k`` the training samples are perturbed within ``start + min(k / ramp_steps, 1) *
    (end - start)`` per axis, where ``end`` is ``data.max_translation`` / ``data.max_rotation_deg``.
    Validation and test perturbations are fixed and unaffected; so are the
    ``data.residual_*`` samples. Add it to a config::

        trainer:
          callbacks:
            - class_path: dxq_lightning.training.curriculum.PerturbationSchedule
              init_args: {start_max_translation: 0.02, start_max_rotation_deg: 1.0, ramp_steps: 1000}

    A sample is drawn when the loader fetches it, a batch or two before its step. With
    ``data.num_workers > 0`` each worker holds its own copy of the dataset, made when the
    epoch's loader starts, so the range then changes once per epoch.

    Args:
        start_max_translation: half-range in metres at step 0 (one value or ``[tx, ty, tz]``).
        start_max_rotation_deg: half-range in degrees at step 0 (one value or ``[roll, pitch, yaw]``).
        ramp_steps: optimizer steps until the full range is reached (``> 0``).
    """

    def __init__(
        self,
        start_max_translation: AxisRange = 0.02,
        start_max_rotation_deg: AxisRange = 1.0,
        ramp_steps: int = 1000,
    ) -> None:
        if int(ramp_steps) < 1:
            raise ValueError(f"PerturbationSchedule.ramp_steps must be >= 1, got {ramp_steps}")
        self.start_translation = axis_ranges(start_max_translation, "PerturbationSchedule.start_max_translation")
        self.start_rotation = axis_ranges(start_max_rotation_deg, "PerturbationSchedule.start_max_rotation_deg")
        self.ramp_steps = int(ramp_steps)
        self._end: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._dataset = None

    def ranges_at(self, step: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``(translation, rotation)`` per-axis half-ranges for optimizer step ``step``."""
        if self._end is None:
            raise RuntimeError("PerturbationSchedule: the end ranges are known once fit starts")
        fraction = step / self.ramp_steps
        return (
            interpolate_ranges(self.start_translation, self._end[0], fraction),
            interpolate_ranges(self.start_rotation, self._end[1], fraction),
        )

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        datamodule = getattr(trainer, "datamodule", None)
        if datamodule is None or not hasattr(datamodule, "dataset"):
            raise ValueError("PerturbationSchedule needs the DXQDataModule (dxq fit with a data: block)")
        self._dataset = datamodule.dataset("train")
        self._end = (self._dataset.max_translation, self._dataset.max_rotation_deg)
        self._apply(trainer.global_step)  # also right after a resume
        if getattr(datamodule, "num_workers", 0):
            logger.info("PerturbationSchedule: with data.num_workers > 0 the range changes once per epoch")

    def on_train_batch_start(self, trainer: L.Trainer, pl_module, batch, batch_idx: int) -> None:
        self._apply(trainer.global_step)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._apply(trainer.global_step)

    def _apply(self, step: int) -> None:
        translation, rotation = self.ranges_at(step)
        self._dataset.max_translation, self._dataset.max_rotation_deg = translation, rotation
