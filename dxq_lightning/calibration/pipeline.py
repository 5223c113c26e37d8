"""The library entry point of ``dxq calibrate``: :func:`calibrate`, usable from a notebook.

1. Every frame: the model and the gated pose layer (or the direct MI fit) give a per-frame
   extrinsic and its quality (mean uncertainty of the kept points, reprojection RMS, kept points).
2. Across frames: one extrinsic from a quality-weighted robust mean on SE(3)
   (:func:`~dxq_lightning.calibration.robust_se3_mean`); frames that disagree are rejected.
3. The image-swap check (:mod:`~dxq_lightning.calibration.image_check`) on frames of round 1.
4. ``iterations > 1``: every frame starts again from the aggregate (the depth image re-rendered
   through it) and steps 1-2 repeat.
5. The outputs (:mod:`~dxq_lightning.calibration.outputs`): ``extrinsic.yaml``,
   ``extrinsic_kitti.txt``, ``frames.csv``, ``report.html`` + ``figures/``.

What differs between the methods (the model, the direct fit, both) is asked of one
:class:`~dxq_lightning.calibration.methods.CalibrationMethod`; the summary is a
:class:`~dxq_lightning.calibration.summary.CalibrationSummary`.

Where the start comes from: ``initial`` (all frames), else the data's own calibration, moved by
``perturb`` when given. Ground truth (for errors): the dataset's own calibration for KITTI data
and for ``perturb``, or ``ground_truth``; a rig folder without them has none.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.estimate import FrameEstimate
from dxq_lightning.calibration.extrinsic_io import read_extrinsic
from dxq_lightning.calibration.methods import calibration_method, constant_intensity_message
from dxq_lightning.calibration.outputs import OutputFolder, pick_overlays, round_rows, write_outputs
from dxq_lightning.calibration.phase_times import PhaseTimes
from dxq_lightning.calibration.quality import assess_quality, check_settings
from dxq_lightning.calibration.report import write_report
from dxq_lightning.calibration.report_frames import frame_edge_agreements, report_drawings
from dxq_lightning.calibration.rounds import quality_evidence, run_rounds, start_check
from dxq_lightning.calibration.summary import CalibrationSummary, build_summary, round_summary
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.layout import layout_source_config
from dxq_lightning.data.sources import DEFAULT_CAMERA, build_source
from dxq_lightning.geometry import inverse_transform, perturbation_from_parameters
from dxq_lightning.precision import slow_bfloat16_message

logger = logging.getLogger(__name__)

__all__ = ["CalibrateOptions", "CalibrationRun", "StartPolicy", "calibrate", "select_frames"]


@dataclass
class CalibrateOptions:
    """Every setting of a calibration run (``dxq calibrate --help`` explains each option)."""

    data: str
    out: str
    ckpt: str | None = None
    method: str | None = None
    estimate: str = "all"
    overwrite: bool = False
    initial: str | None = None
    perturb: Sequence[float] | None = None
    ground_truth: str | None = None
    kind: str = "auto"
    camera: str | None = None
    date: str | None = None
    drive: str | None = None
    sequence: Sequence[str] | None = None
    split: str = "training"
    velodyne: str = "velodyne"
    frames: int | None = None
    iterations: int = 1
    image_size: Sequence[int] | None = None
    batch_size: int = 4
    memory_limit_gb: float | None = None
    min_points: int = 500
    max_points: int | None = None
    overlays: int = 3
    device: str = "auto"
    progress: bool = True
    image_check_frames: int = 16
    max_correction: Sequence[float] = (0.15, 7.5)
    """How far the start may be off, per axis: metres and degrees (the training range plus a margin)."""
    accuracy: Sequence[float] = (5.0, 1.0)
    """The accuracy needed, centimetres and degrees: wider 95 % half-widths make the result ``uncertain``."""
    min_frames: int = 3
    """Fewer usable frames make the result ``uncertain``."""
    start_check: bool = True
    """Run the method again on a few frames from a second start (the result moved by half ``max_correction``)."""
    flip_averaging: bool | None = None
    """Also run the network on the mirrored inputs and fuse the flows; ``None``: the checkpoint's setting."""
    precision: str = "32-true"
    """The network's arithmetic: ``32-true``, or ``bf16-mixed`` (bfloat16 autocast for the network's layers;
    the renderer, the correlation volume and the pose layer stay in float32 / float64)."""
    command: str = "dxq_lightning.calibration.calibrate(...)"
    """How the run was started, as the report and ``extrinsic.yaml`` record it."""


@dataclass
class CalibrationRun:
    """What :func:`calibrate` returns.

    Attributes:
        extrinsic: ``(4, 4)`` the final extrinsic (LiDAR to camera).
        rows: the ``frames.csv`` rows, every round and frame.
        summary: what ``extrinsic.yaml``, the report and the printed lines say.
        paths: the files written (inside ``out``).
    """

    extrinsic: np.ndarray
    rows: list[dict[str, Any]]
    summary: CalibrationSummary
    paths: list[Path]

    @property
    def image_check(self) -> dict[str, Any] | None:
        """The image-swap check's outcome (:class:`~dxq_lightning.calibration.ImageCheck` as a dict)."""
        return self.summary.image_check

    @property
    def quality(self) -> dict[str, Any]:
        """``{"verdict", "reasons", "uncertainty_95"}``; with ``failed``, ``extrinsic`` is the rejected result."""
        return self.summary.quality

    @property
    def verdict(self) -> str:
        """``"ok"``, ``"uncertain"`` or ``"failed"`` (then ``extrinsic`` is not a calibration)."""
        return self.quality["verdict"]

    @property
    def uncertainty_95(self) -> dict[str, float]:
        """The 95 % half-width per axis: ``x_cm``, ``y_cm``, ``z_cm``, ``roll_deg``, ``pitch_deg``, ``yaw_deg``."""
        return self.quality["uncertainty_95"]


def calibrate(
    data: str | Path,
    out: str | Path,
    ckpt: str | Path | None = None,
    *,
    warn: Callable[[str], None] | None = None,
    **options: Any,
) -> CalibrationRun:
    """Calibrate a rig: per-frame estimates, their robust aggregate, the checks, the outputs in ``out``.

    Args:
        data: a rig folder (``images/``, ``points/``, ``calib.yaml``) or a KITTI dataset folder
            (KITTI raw: its root, a date or a drive folder).
        out: the output folder, written in full at the end or not at all.
        ckpt: a trained DXQ-Net checkpoint (``method="mi"`` needs none).
        warn: called with every warning (a skipped frame, a failed image check, a smaller batch);
            default: this module's logger.
        **options: the other :class:`CalibrateOptions` (``iterations=2``, ``perturb=[...]``,
            ``initial="start.yaml"``, ``frames=20``, ``image_size=(256, 832)`` ...).

    Returns:
        A :class:`CalibrationRun`.

    Raises:
        CalibrateError: a bad option, or no frame could be calibrated (the message names what to fix).
        DataError: a data file or folder is missing or malformed (the message names it).
    """
    unknown = sorted(set(options) - {f.name for f in dataclasses.fields(CalibrateOptions)})
    if unknown:
        raise TypeError(f"calibrate() got unknown options {unknown}")
    args = CalibrateOptions(data=str(data), out=str(out), ckpt=None if ckpt is None else str(ckpt), **options)
    _check_counts(args)
    inputs = {"--data": args.data, "--ckpt": args.ckpt, "--initial": args.initial, "--ground_truth": args.ground_truth}
    output = OutputFolder(args.out, args.overwrite, inputs)
    try:
        device = _device(args.device)
        warn = warn or logger.warning
        bf16 = args.precision == "bf16-mixed"
        slow = slow_bfloat16_message("--precision bf16-mixed", device.type) if bf16 else None
        if slow:
            warn(slow)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            summary, rows = _calibrate_into(output.staging, args, device, warn)
        summary.paths = output.publish(summary.paths)
    except BaseException:
        output.discard()
        raise
    return CalibrationRun(summary.final.T, rows, summary, summary.paths)


PRECISIONS = ("32-true", "bf16-mixed")
"""``--precision`` values, named as the trainer's ``precision`` setting."""

COUNT_LIMITS = {
    "frames": (1, 10**7),
    "iterations": (1, 100),
    "batch_size": (1, 4096),
    "min_points": (1, 10**9),
    "max_points": (1, 10**9),
    "overlays": (0, 1000),
    "image_check_frames": (0, 10**6),
}
"""``(least, most)`` of each count option: the most is far beyond use, but bounds the loops and lists."""


def _check_counts(args: CalibrateOptions) -> None:
    for name, (minimum, maximum) in COUNT_LIMITS.items():
        value = getattr(args, name)
        if value is not None and value < minimum:
            raise CalibrateError(f"--{name} {value}: must be >= {minimum}")
        if value is not None and value > maximum:
            raise CalibrateError(f"--{name} {value}: must be <= {maximum:,}")
    if args.precision not in PRECISIONS:
        raise CalibrateError(f"--precision {args.precision}: expected one of {', '.join(PRECISIONS)}")
    if args.image_size is not None and not all(8 <= int(v) <= 16384 for v in args.image_size):
        raise CalibrateError(f"--image_size {' '.join(map(str, args.image_size))}: each side must be from 8 to 16384")
    if args.perturb is not None and not all(math.isfinite(v) for v in args.perturb):
        shown = " ".join(f"{v:g}" for v in args.perturb)
        raise CalibrateError(f"--perturb {shown}: every value must be a finite number (metres, degrees)")
    limit = args.memory_limit_gb
    if limit is not None and not (math.isfinite(limit) and limit > 0):
        raise CalibrateError(f"--memory_limit_gb {args.memory_limit_gb}: must be a positive number")


def open_source(args: CalibrateOptions) -> tuple[Sequence, str, str]:
    """``(frame source, kind, camera)`` for ``data``."""
    cfg = layout_source_config(
        args.data, args.kind, date=args.date, drive=args.drive, sequences=list(args.sequence or []) or None,
        split=args.split, velodyne=args.velodyne, camera=args.camera,
    )  # fmt: skip
    try:
        source = build_source(cfg)
    except DataError:
        raise
    except ValueError as err:  # e.g. an unknown camera name
        raise CalibrateError(f"--data {args.data} ({cfg.kind}): {err}") from None
    camera = getattr(source, "camera", None) or cfg.camera or DEFAULT_CAMERA.get(cfg.kind, "camera")
    return source, cfg.kind, camera


@dataclass
class StartPolicy:
    """Where round 1 starts and what counts as ground truth.

    - ``--initial``: every frame starts there;
    - else the data's own calibration, moved by ``--perturb`` when given (``T @ inv(dT)``).

    Ground truth: ``--ground_truth``; else the data's own calibration for KITTI data, and for
    a rig folder only with ``--perturb`` (then ``calib.yaml`` is the known answer).
    """

    initial: np.ndarray | None
    dT_inv: np.ndarray | None
    reference: np.ndarray | None
    truth_is_source: bool

    @classmethod
    def from_options(cls, args: CalibrateOptions, kind: str, camera: str) -> StartPolicy:
        kitti_camera = None if kind == "folder" else camera
        initial = read_extrinsic(args.initial, kitti_camera) if args.initial else None
        reference = read_extrinsic(args.ground_truth, kitti_camera) if args.ground_truth else None
        dT_inv = None
        if args.perturb is not None:
            dT = perturbation_from_parameters(torch.tensor([args.perturb], dtype=torch.float64))
            dT_inv = inverse_transform(dT)[0].numpy()
        truth_is_source = reference is None and (kind != "folder" or dT_inv is not None)
        return cls(initial, dT_inv, reference, truth_is_source)

    def start(self, index: int, frame) -> np.ndarray:
        if self.initial is not None:
            return self.initial
        return frame.T_cam_lidar @ self.dT_inv if self.dT_inv is not None else frame.T_cam_lidar

    def truth(self, est: FrameEstimate) -> np.ndarray | None:
        if est.T_source is None:
            return None
        return est.T_source if self.truth_is_source else self.reference


def select_frames(n: int, wanted: int | None) -> list[int]:
    """``wanted`` indices spread evenly over ``range(n)`` (all when None or >= n)."""
    if wanted is None or wanted >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, wanted).round().astype(int).tolist()))


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise CalibrateError(f"--device {name}: {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise CalibrateError(f"--device {name}: CUDA is not available on this machine")
    return device


def _calibrate_into(
    out: Path, args: CalibrateOptions, device: torch.device, warn: Callable[[str], None]
) -> tuple[CalibrationSummary, list[dict[str, Any]]]:
    """The whole calibration on ``device``, its files written into the (staging) folder ``out``: ``(summary, rows)``."""
    try:
        settings = check_settings(args.max_correction, args.accuracy, args.min_frames)
    except ValueError as err:
        raise CalibrateError(str(err)) from None
    times = PhaseTimes()
    with times.phase("model"):
        method = calibration_method(args, device)
    with times.phase("data"):
        source, kind, camera = open_source(args)
        indices = select_frames(len(source), args.frames)
        image_size = method.image_size(args, source, indices)
        method.fit_batches(args, image_size, warn)
        policy = StartPolicy.from_options(args, kind, camera)
    with times.phase("rounds"):
        outcomes, first_starts = run_rounds(args, method.rounds, source, indices, policy.start, image_size, settings)
    warned: set[str] = set()
    truth: dict[int, np.ndarray] = {}
    for est in (e for o in outcomes for e in o.estimates):
        if est.skipped and est.skipped not in warned:
            warned.add(est.skipped)
            warn(est.skipped)
        if (T_truth := policy.truth(est)) is not None:
            truth[est.index] = T_truth
    if (message := constant_intensity_message(args, outcomes[0].estimates)) is not None:
        warn(message)  # once: every round reads the same scans
    with times.phase("image check"):
        image_check = method.image_check(args, source, policy.start, image_size, outcomes[0], select_frames)
    if image_check is not None and image_check.passed is False:
        warn(image_check.message)
    shift = None
    if args.start_check:
        with times.phase("start check"):
            shift = start_check(args, method.rounds, source, indices, image_size, outcomes[-1], settings,
                                select_frames, warn)  # fmt: skip
    rows: list[dict[str, Any]] = []
    for r, o in enumerate(outcomes, start=1):
        rows += round_rows(r, o.estimates, o.weights, o.result, o.used, truth, o.refused)
    rounds = [round_summary(r, o, first_starts, truth) for r, o in enumerate(outcomes, start=1)]

    checkpoint_name = str(args.ckpt) if args.ckpt else "none (--method mi)"
    names = [calibration_round.name for calibration_round in method.rounds]
    summary = build_summary(args.command, checkpoint_name, args.data, kind, camera, image_size, names,
                            len(indices), rows, rounds, truth, first_starts)  # fmt: skip
    summary.image_check = None if image_check is None else image_check.as_dict()
    evidence = quality_evidence(method.name, outcomes, summary.initial.T, image_check, args.image_check_frames > 0,
                                shift)  # fmt: skip
    quality = assess_quality(evidence, settings)
    summary.quality = quality.as_dict()
    summary.quality_evidence = quality.evidence_dict() | {"settings": dataclasses.asdict(settings)}
    if quality.verdict == "failed":
        warn("the calibration FAILED its quality check: " + "; ".join(r.message for r in quality.reasons
             if r.verdict == "failed") + "; the result is not written as a calibration")  # fmt: skip
    with times.phase("outputs"):
        paths = write_outputs(out, summary, rows)
    last = [row for row in rows if row["round"] == len(names)]
    with times.phase("report"):
        drawings = report_drawings(source, pick_overlays(last, args.overlays), first_starts, outcomes[-1].mean,
                                   truth, method.network_views(args, image_size), args.progress)  # fmt: skip
        agreements = frame_edge_agreements(source, last, first_starts, outcomes[-1].mean, progress=args.progress)
        paths.append(write_report(out, summary, rows, drawings, names, agreements))
        method.finish(out, outcomes[-1], summary)
    summary.paths = paths
    summary.phase_seconds = dict(times.seconds)
    return summary, rows
