"""Lightning callbacks of the ``dxq`` CLI."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import BasePredictionWriter

from dxq_lightning.geometry import ERROR_KEYS, calibration_error, matrix_to_euler
from dxq_lightning.training.confined import ModelCheckpoint

PREDICTION_COLUMNS = (
    ["index", "frame_id", "ok", "kept_points", "mean_sigma_kept", "rms_px"]
    + [f"T_pred_{r}{c}" for r in range(3) for c in range(4)]
    + ["tx_m", "ty_m", "tz_m", "roll_deg", "pitch_deg", "yaw_deg"]
)


class PredictionWriter(BasePredictionWriter):
    """Write one CSV row per predicted frame: ``T_pred``, its quality, and errors when known.

    Errors against the frame's own calibration (``T_gt``) are added as ``initial_*`` and
    ``calibrated_*`` columns; for an own rig without ground truth they only say how far the
    prediction moved from the starting extrinsic.

    Args:
        filename: CSV name inside the run folder (``trainer.log_dir``).
    """

    def __init__(self, filename: str = "predictions.csv") -> None:
        super().__init__(write_interval="batch")
        self.filename = filename
        self._path: Path | None = None

    def on_predict_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        out_dir = Path(trainer.log_dir or trainer.default_root_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        suffix = f".rank{trainer.global_rank}" if trainer.world_size > 1 else ""
        self._path = out_dir / (Path(self.filename).stem + suffix + Path(self.filename).suffix)
        header = (
            PREDICTION_COLUMNS
            + [f"initial_{k}" for k in ERROR_KEYS]
            + [f"calibrated_{k}" for k in ERROR_KEYS]
        )
        with self._path.open("w", newline="") as f:
            csv.writer(f).writerow(header)

    def write_on_batch_end(
        self,
        trainer,
        pl_module,
        prediction: dict[str, Any],
        batch_indices,
        batch,
        batch_idx,
        dataloader_idx=0,
    ) -> None:
        assert self._path is not None
        T_pred = prediction["T_pred"].detach().double().cpu()
        T_gt = prediction["T_gt"].detach().double().cpu()
        T_init = prediction["T_init"].detach().double().cpu()
        euler = torch.rad2deg(matrix_to_euler(T_pred[:, :3, :3]))
        initial, calibrated = calibration_error(T_init, T_gt), calibration_error(T_pred, T_gt)
        with self._path.open("a", newline="") as f:
            writer = csv.writer(f)
            for b in range(T_pred.shape[0]):
                row = [
                    int(prediction["index"][b]),
                    prediction["frame_id"][b],
                    int(bool(prediction["ok"][b])),
                    int(prediction["kept_points"][b]),
                    f"{float(prediction['mean_sigma_kept'][b]):.6g}",
                    f"{float(prediction['rms_px'][b]):.6g}",
                ]
                row += [f"{v:.9g}" for v in T_pred[b, :3, :].reshape(-1).tolist()]
                row += [f"{v:.9g}" for v in T_pred[b, :3, 3].tolist()] + [
                    f"{v:.6g}" for v in euler[b].tolist()
                ]
                row += [f"{float(initial[k][b]):.6g}" for k in ERROR_KEYS]
                row += [f"{float(calibrated[k][b]):.6g}" for k in ERROR_KEYS]
                writer.writerow(row)

    @property
    def path(self) -> Path | None:
        """The CSV written by the last ``predict`` run."""
        return self._path


class LastCheckpoint(ModelCheckpoint):
    """A :class:`ModelCheckpoint` that also saves when training ends between two of its triggers.

    With ``every_n_train_steps: N`` Lightning saves at the multiples of N only, so a run whose
    ``max_steps`` is not one would end with ``last.ckpt`` up to N - 1 steps behind its final weights
    (and ``--model.init_from`` or an export would silently start from them). At the end of a fit this
    callback saves once more, unless it already saved at that step. An interrupted run still keeps
    the checkpoint of its last trigger; a sanity check or ``fast_dev_run`` saves nothing.
    """

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_train_end(trainer, pl_module)
        # the skip also covers a run of no steps (nothing saved yet counts as step 0)
        if not self._should_skip_saving_checkpoint(trainer):
            self._save_topk_checkpoint(trainer, self._monitor_candidates(trainer))


__all__ = ["LastCheckpoint", "PredictionWriter"]
