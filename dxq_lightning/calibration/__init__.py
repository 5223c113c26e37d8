"""Calibrating a rig with a trained model: per-frame estimates, their robust aggregate, I/O, report.

``estimate`` (model + gated pose layer per frame) -> ``aggregate`` (quality-weighted robust
mean on SE(3)) -> ``extrinsic_io`` (read the start, write the result), ``outputs``
(``frames.csv``, the summary, the output folder) and ``report`` (HTML with overlays,
uncertainty maps and quality charts); ``image_check`` asks whether the correction depends on
the camera image at all; ``memory`` sizes the batches. :func:`calibrate` (``pipeline``) wires
them, asking what differs between the methods of a ``methods.CalibrationMethod``, and returns
a :class:`CalibrationRun` with its :class:`CalibrationSummary` (``summary``); ``dxq calibrate``
(:mod:`dxq_lightning.cli.calibrate`) is its command line.
"""

from dxq_lightning.calibration.aggregate import (
    RobustMean,
    frame_distances,
    quality_weights,
    robust_se3_mean,
    robust_threshold,
)
from dxq_lightning.calibration.estimate import (
    FrameEstimate,
    estimate_frames,
    frame_file,
    frame_views,
    load_model,
    prepare_sample,
    run_batch,
    training_image_size,
)
from dxq_lightning.calibration.extrinsic_io import (
    kitti_tr_line,
    read_extrinsic,
    translation_and_rpy,
    write_extrinsic_yaml,
    write_kitti_tr,
)
from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.image_check import ImageCheck, image_swap_check
from dxq_lightning.calibration.pipeline import CalibrateOptions, CalibrationRun, calibrate
from dxq_lightning.calibration.report import write_report
from dxq_lightning.calibration.summary import CalibrationSummary

__all__ = [
    "CalibrateError",
    "CalibrateOptions",
    "CalibrationRun",
    "CalibrationSummary",
    "FrameEstimate",
    "ImageCheck",
    "RobustMean",
    "calibrate",
    "estimate_frames",
    "frame_distances",
    "frame_file",
    "frame_views",
    "image_swap_check",
    "kitti_tr_line",
    "load_model",
    "prepare_sample",
    "quality_weights",
    "read_extrinsic",
    "robust_se3_mean",
    "robust_threshold",
    "run_batch",
    "training_image_size",
    "translation_and_rpy",
    "write_extrinsic_yaml",
    "write_kitti_tr",
    "write_report",
]
