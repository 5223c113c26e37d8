"""``dxq calibrate``: a better extrinsic for a drifted rig from a trained DXQ-Net, and reasons to trust it.

    dxq calibrate --ckpt MODEL.ckpt --data DATA --out DIR
                  [--initial EXTRINSIC | --perturb TX TY TZ ROLL PITCH YAW]
                  [--frames N] [--iterations K] [--image-size H W] ...

1. Every frame: the model and the gated pose layer give a per-frame extrinsic and its
   quality (mean uncertainty of the kept points, reprojection RMS, number of kept points).
2. Across frames: one extrinsic from a quality-weighted robust mean on SE(3)
   (:func:`~dxq_lightning.calibration.robust_se3_mean`); frames that disagree are rejected.
3. The image-swap check (:mod:`~dxq_lightning.calibration.image_check`): up to
   ``--image-check-frames`` frames of round 1 run again with another frame's camera image. A model
   that matches the scan to the image must then give another answer; if it gives about the same
   one, its correction comes from a prior (such as its training rig's extrinsic) and a warning says so.
4. ``--iterations K > 1``: every frame starts again from the aggregate (the depth image is
   re-rendered through it) and steps 1-2 repeat, K rounds in all.
5. Outputs in DIR: ``extrinsic.yaml``, ``extrinsic_kitti.txt`` (a KITTI ``Tr`` line),
   ``frames.csv`` (every round, every frame), ``report.html`` + ``figures/``.

Where the start comes from: ``--initial`` (all frames), else the data's own calibration
(``calib.yaml`` of a rig folder, the dataset's files for KITTI), moved by ``--perturb``
when given. Ground truth (for errors): the dataset's own calibration for KITTI data and for
``--perturb``, or ``--ground-truth``; a rig folder without them has none.

Bad input (a file that is missing, malformed or of an unknown format, a checkpoint that is
not DXQ-Net's, an image size the model cannot take) exits with code 2 and one line naming
the file or option; a bad frame is reported and skipped.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import shlex
import shutil
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dxq_lightning.calibration import (
    FrameEstimate,
    ImageCheck,
    estimate_frames,
    frame_views,
    image_swap_check,
    kitti_tr_line,
    load_model,
    prepare_sample,
    quality_weights,
    read_extrinsic,
    robust_se3_mean,
    smallest_input,
    training_image_size,
    translation_and_rpy,
    write_extrinsic_yaml,
    write_kitti_tr,
    write_report,
)
from dxq_lightning.calibration.extrinsic_io import correction_fields, rotation_fields
from dxq_lightning.calibration.direct.calibrate_round import (
    METHODS,
    append_to_outputs,
    confidence_lines,
    direct_round,
    frame_image_size,
    resolve_method,
    round_methods,
)
from dxq_lightning.calibration.direct.refine import ESTIMATES
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.sources import DEFAULT_CAMERA, SourceConfig, build_source
from dxq_lightning.geometry import (
    ERROR_KEYS,
    calibration_error,
    inverse_transform,
    perturbation_from_parameters,
)

KINDS = ("auto", "folder", "kitti_raw", "kitti_odometry", "kitti_object", "kitti360")
ERROR_COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")
"""Ground-truth error columns of ``frames.csv`` (cm and degrees), the paper's metrics."""


class CalibrateError(Exception):
    """A user error: bad option, file or data. The message names what to fix."""


# -- arguments -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dxq calibrate",
        description="Calibrate a LiDAR-camera rig with a trained DXQ-Net checkpoint.",
        epilog="example: dxq calibrate --ckpt model.ckpt --data my_rig --out calib_out --iterations 2",
    )
    p.add_argument("--ckpt", help="trained DXQ-Net checkpoint (.ckpt); --method mi needs none")
    p.add_argument(
        "--method", choices=METHODS,
        help="dxq: the trained model; mi: direct mutual-information + depth-edge refinement, no model; "
        "dxq+mi: the model, then the direct refinement from its result (default: dxq with --ckpt, else mi)",
    )  # fmt: skip
    p.add_argument(
        "--estimate", choices=ESTIMATES, default="all",
        help="direct refinement: all 6 axes, or rotation only keeping the start's translation (default: all)",
    )  # fmt: skip
    p.add_argument(
        "--data", required=True, help="rig folder (images/, points/, calib.yaml) or a KITTI dataset root"
    )
    p.add_argument("--out", required=True, help="output folder (written in full at the end, or not at all)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out folder")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--initial", help="extrinsic to start from: YAML/JSON 4x4 or KITTI calib file "
                       "(default: the data's own calibration)")  # fmt: skip
    start.add_argument(
        "--perturb", nargs=6, type=float, metavar=("TX", "TY", "TZ", "ROLL", "PITCH", "YAW"),
        help="start from the data's own calibration T moved by dT (metres, degrees): T @ inv(dT); "
        "T is then the ground truth",
    )  # fmt: skip
    p.add_argument(
        "--ground-truth", help="reference extrinsic for errors (YAML/JSON 4x4 or KITTI calib file)"
    )
    p.add_argument(
        "--kind", choices=KINDS, default="auto", help="data layout (default: auto, detected from the folder)"
    )
    p.add_argument("--camera", help="camera folder (KITTI: image_2 / image_02 / image_00 ...)")
    p.add_argument("--date", help="kitti_raw: recording date, e.g. 2011_09_26 (default: the only one)")
    p.add_argument("--drive", help="kitti_raw: drive number, e.g. 0005 (default: the only one)")
    p.add_argument(
        "--sequence", nargs="+", help="kitti_odometry / kitti360: sequence(s) (default: the only one)"
    )
    p.add_argument("--split", default="training", help="kitti_object: split folder (default: training)")
    p.add_argument(
        "--velodyne", default="velodyne", help="kitti_object: velodyne (default) or velodyne_reduced"
    )
    p.add_argument("--frames", type=int, help="use N frames spread evenly over the data (default: all)")
    p.add_argument(
        "--iterations",
        type=int,
        default=1,
        help="rounds K: re-run every frame from the aggregate K-1 times (default: 1)",
    )
    p.add_argument("--image-size", nargs=2, type=int, metavar=("H", "W"),
                   help="network input size, multiples of 8 (default: the training size, else the frame size "
                   "rounded down to multiples of 8)")  # fmt: skip
    p.add_argument("--batch-size", type=int, default=4, help="frames per network call (default: 4)")
    p.add_argument(
        "--memory-limit-gb", type=float,
        help="memory the network may use (default: what the device has available); a larger estimate "
        "lowers --batch-size, then switches to the on-demand correlation, else stops",
    )  # fmt: skip
    p.add_argument(
        "--min-points",
        type=int,
        default=500,
        help="skip frames with fewer LiDAR points in view (default: 500)",
    )
    p.add_argument("--max-points", type=int, help="cap on LiDAR points per frame (random subset)")
    p.add_argument("--overlays", type=int, default=3, help="frames drawn in the report (default: 3)")
    p.add_argument(
        "--device", default="auto", help="cpu, cuda, cuda:1 ... (default: auto, cuda when available)"
    )
    p.add_argument("--threads", type=int, help="CPU threads for torch (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--image-check-frames", type=int, default=16,
        help="frames of the image-swap check: round 1 again with another frame's camera image, which "
        "should change the result (default: 16; 0 turns the check off)",
    )  # fmt: skip
    return p


def _check_counts(args: argparse.Namespace) -> None:
    for name, minimum in (("frames", 1), ("iterations", 1), ("batch_size", 1), ("min_points", 1),
                          ("max_points", 1), ("overlays", 0), ("threads", 1)):  # fmt: skip
        value = getattr(args, name)
        if value is not None and value < minimum:
            raise CalibrateError(f"--{name.replace('_', '-')} {value}: must be >= {minimum}")
    if args.perturb is not None and not all(math.isfinite(v) for v in args.perturb):
        shown = " ".join(f"{v:g}" for v in args.perturb)
        raise CalibrateError(f"--perturb {shown}: every value must be a finite number (metres, degrees)")
    limit = args.memory_limit_gb
    if limit is not None and not (math.isfinite(limit) and limit > 0):
        raise CalibrateError(f"--memory-limit-gb {args.memory_limit_gb}: must be a positive number")


# -- data ------------------------------------------------------------------------------------
DATE_PATTERN = re.compile(r"^\d{4}_\d{2}_\d{2}$")


def detect_kind(data: Path) -> str:
    """The layout of ``data``: a rig folder or one of the KITTI layouts."""
    if (data / "calib.yaml").is_file():
        return "folder"
    if (data / "sequences").is_dir():
        return "kitti_odometry"
    if (data / "data_2d_raw").is_dir():
        return "kitti360"
    if any(
        d.is_dir() and DATE_PATTERN.match(d.name) and (d / "calib_cam_to_cam.txt").is_file()
        for d in data.iterdir()
    ):
        return "kitti_raw"
    if any((data / s / "calib").is_dir() for s in ("training", "testing")):
        return "kitti_object"
    raise CalibrateError(
        f"--data {data}: cannot tell the layout (no calib.yaml, sequences/, data_2d_raw/, "
        "<date>/calib_cam_to_cam.txt or training/calib/); pass --kind"
    )


def _only(choices: list[str], option: str, where: Path) -> str:
    if len(choices) == 1:
        return choices[0]
    found = ", ".join(choices) if choices else "none"
    raise CalibrateError(f"{option}: required, {where} holds {len(choices)} candidates ({found})")


def source_config(args: argparse.Namespace, data: Path, kind: str) -> SourceConfig:
    """The :class:`SourceConfig` for the data, filling unique defaults (date, drive, sequence)."""
    if kind == "folder":
        return SourceConfig(kind="folder", root=str(data))
    if kind == "kitti_raw":
        date = args.date or _only(
            sorted(d.name for d in data.iterdir() if d.is_dir() and DATE_PATTERN.match(d.name)),
            "--date",
            data,
        )
        drives = sorted(
            m.group(1) for d in (data / date).glob(f"{date}_drive_*_sync") if (m := re.match(rf"{date}_drive_(.+)_sync$", d.name))
        ) if (data / date).is_dir() else []  # fmt: skip
        drive = args.drive or _only(drives, "--drive", data / date)
        return SourceConfig(kind=kind, root=str(data), date=date, sequences=[drive], camera=args.camera)
    if kind == "kitti_odometry":
        sequences = args.sequence or [
            _only(
                sorted(d.name for d in (data / "sequences").iterdir() if d.is_dir()),
                "--sequence",
                data / "sequences",
            )
        ]
        return SourceConfig(kind=kind, root=str(data), sequences=sequences, camera=args.camera)
    if kind == "kitti360":
        base = data / "data_2d_raw"
        sequences = args.sequence or [
            _only(
                sorted(d.name for d in base.iterdir() if d.is_dir()) if base.is_dir() else [],
                "--sequence",
                base,
            )
        ]
        return SourceConfig(kind=kind, root=str(data), sequences=sequences, camera=args.camera)
    return SourceConfig(
        kind=kind, root=str(data), split=args.split, velodyne=args.velodyne, camera=args.camera
    )


def open_source(args: argparse.Namespace) -> tuple[Sequence, str, str]:
    """``(frame source, kind, camera)`` for ``--data``."""
    data = Path(args.data)
    if not data.is_dir():
        raise CalibrateError(f"--data {data}: folder does not exist")
    kind = detect_kind(data) if args.kind == "auto" else args.kind
    cfg = source_config(args, data, kind)
    try:
        source = build_source(cfg)
    except DataError:
        raise
    except ValueError as err:  # e.g. an unknown camera name
        raise CalibrateError(f"--data {data} ({kind}): {err}") from None
    camera = getattr(source, "camera", None) or cfg.camera or DEFAULT_CAMERA.get(kind, "camera")
    return source, kind, camera


def select_frames(n: int, wanted: int | None) -> list[int]:
    """``wanted`` indices spread evenly over ``range(n)`` (all when None or >= n)."""
    if wanted is None or wanted >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, wanted).round().astype(int).tolist()))


def network_image_size(args, module, checkpoint, source, indices) -> tuple[int, int]:
    """``--image-size``, else the training size, else the first frame's size rounded down to 8."""
    if args.image_size is not None:
        H, W = args.image_size
        origin = f"--image-size {H} {W}"
    else:
        size = training_image_size(checkpoint, args.ckpt)
        if size is not None:
            (H, W), origin = size, f"the training image size {size[0]}x{size[1]} of {args.ckpt}"
        else:
            frame_size = getattr(source, "image_size", None)
            for i in indices if frame_size is None else ():
                try:
                    frame_size = source[i].image_size
                    break
                except (DataError, ValueError):
                    continue
            if frame_size is None:
                raise CalibrateError(f"--data {args.data}: no frame could be read to find the image size")
            H, W = (s // 8 * 8 for s in frame_size)
            origin = f"the image size {H}x{W} (frames of {frame_size[0]}x{frame_size[1]} rounded down to multiples of 8)"
    smallest = smallest_input(module)
    if H % 8 or W % 8 or H < smallest or W < smallest:
        raise CalibrateError(
            f"{origin}: the model needs both sides to be multiples of 8 and at least {smallest}; "
            "pass e.g. --image-size 256 832"
        )
    return int(H), int(W)


BYTES_PER_PIXEL = 650
"""Activations of one inference pass per input pixel, besides the correlation volume (bytes).

Measured with ``benchmarks/calibrate_memory.py`` (peak RSS of the paper-size network on the CPU:
about 480 B/px with the on-demand correlation at 480 x 1536, 650 at 256 x 832): the larger one."""


def estimate_peak_bytes(image_size: tuple[int, int], batch_size: int, corr: str, levels: int = 4) -> int:
    """Peak memory (bytes) of one network call on ``batch_size`` frames of ``image_size``.

    ``all_pairs`` stores the correlation of every 1/8-resolution pixel with every other one,
    ``N^2`` float32 for ``N = HW / 64``, plus its pooled pyramid (``1 + 1/4 + 1/16 ...``): 4.2 GB
    for one 1080 x 1920 frame. ``on_demand`` computes the lookups as needed and leaves only the
    per-pixel activations.
    """
    H, W = image_size
    n = (H // 8) * (W // 8)
    volume = 4 * n * n * sum(4.0**-level for level in range(levels)) if corr == "all_pairs" else 0.0
    return int(batch_size * (volume + BYTES_PER_PIXEL * H * W))


def available_memory_bytes(device: torch.device) -> int | None:
    """Free memory of ``device``: CUDA's free memory, else the system's ``MemAvailable``."""
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def fit_to_memory(module, image_size, batch_size: int, device, limit_gb: float | None) -> int:
    """The batch size (and correlation mode, set on ``module``) whose estimated peak fits in memory.

    Tries smaller batches with the network's correlation, then the on-demand correlation; says
    so on stderr when it changes anything.

    Raises:
        CalibrateError: not even one frame with the on-demand correlation fits.
    """
    budget = limit_gb * 2**30 if limit_gb is not None else available_memory_bytes(device)
    if budget is None:
        return batch_size
    levels, corr = int(module.net.levels), module.net.corr
    modes = [corr] if corr == "on_demand" else [corr, "on_demand"]
    for mode in modes:
        for batch in range(batch_size, 0, -1):
            if estimate_peak_bytes(image_size, batch, mode, levels) <= budget:
                if (mode, batch) != (corr, batch_size):
                    module.net.corr = mode
                    need = estimate_peak_bytes(image_size, batch_size, corr, levels) / 2**30
                    sys.stderr.write(
                        f"dxq calibrate: warning: {image_size[0]}x{image_size[1]} at --batch-size {batch_size} "
                        f"with corr {corr} needs about {need:.1f} GiB, {budget / 2**30:.1f} GiB available: "
                        f"using --batch-size {batch} and corr {mode}\n"
                    )
                return batch
    need = estimate_peak_bytes(image_size, 1, "on_demand", levels) / 2**30
    raise CalibrateError(
        f"--image-size {image_size[0]} {image_size[1]}: one frame needs about {need:.1f} GiB even with the "
        f"on-demand correlation, {budget / 2**30:.1f} GiB available; pass a smaller --image-size "
        "(or --memory-limit-gb)"
    )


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


# -- the output folder -----------------------------------------------------------------------
class OutputFolder:
    """``--out``, written all at once: files go to a hidden folder beside it, renamed at the end.

    Created before any work, so an unwritable place fails at once; an error or an interrupt
    leaves ``--out`` as it was (:meth:`discard` removes the hidden folder).
    """

    def __init__(self, out: str | Path, overwrite: bool) -> None:
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise CalibrateError(f"--out {self.out}: exists and is not a folder")
        if self.out.is_dir() and any(self.out.iterdir()) and not overwrite:
            raise CalibrateError(f"--out {self.out}: folder is not empty; pass --overwrite to replace it")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-", dir=self.out.parent))
        except OSError as err:
            raise CalibrateError(f"--out {self.out}: cannot write there ({err.strerror or err})") from None

    def publish(self, paths: list[Path]) -> list[Path]:
        """Move the finished folder into place (replacing an old one); ``paths`` as they are then."""
        old = None
        if self.out.exists():
            old = self.out.with_name(f".{self.out.name}.old-{os.getpid()}")
            self.out.rename(old)
        self.staging.rename(self.out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return [self.out / p.relative_to(self.staging) for p in paths]

    def discard(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)


# -- the rounds ------------------------------------------------------------------------------
def _errors(T: np.ndarray, T_truth: np.ndarray) -> dict[str, float]:
    e = calibration_error(torch.as_tensor(T)[None], torch.as_tensor(T_truth)[None])
    return {k: float(v[0]) for k, v in e.items()}


def _pose_columns(prefix: str, T: np.ndarray | None) -> dict[str, Any]:
    """Translation and unit quaternion (no gimbal lock) of an absolute extrinsic."""
    names = ("tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz")
    if T is None:
        return {f"{prefix}{n}": "" for n in names}
    values = [*T[:3, 3], *rotation_fields(T)["rotation_quaternion_wxyz"]]
    return {f"{prefix}{n}": repr(float(v)) for n, v in zip(names, values)}


def _correction_columns(T_start: np.ndarray | None, T: np.ndarray | None) -> dict[str, Any]:
    """The frame's correction ``inv(T_start) @ T`` in small, well-conditioned angles."""
    names = ("corr_tx_m", "corr_ty_m", "corr_tz_m", "corr_roll_deg", "corr_pitch_deg", "corr_yaw_deg")
    if T_start is None or T is None:
        return {n: "" for n in (*names, "corr_angle_deg")}
    c = correction_fields(T_start, T)
    row = {n: repr(v) for n, v in zip(names, [*c["translation_m"], *c["rotation_rpy_deg"]])}
    return row | {"corr_angle_deg": repr(c["angle_deg"])}


def round_rows(
    round_number: int,
    estimates: list[FrameEstimate],
    weights: np.ndarray,
    result,
    used: list[int],
    truth: dict[int, np.ndarray],
) -> list[dict[str, Any]]:
    """The ``frames.csv`` rows of one round."""
    position = {k: j for j, k in enumerate(used)}
    total = float(weights.sum()) or 1.0
    rows = []
    for k, est in enumerate(estimates):
        row: dict[str, Any] = {"round": round_number, "index": est.index, "frame_id": est.frame_id}
        if est.skipped is not None:
            row.update(status="skipped", message=est.skipped)
        elif k not in position:
            row.update(
                status="failed", message=f"{est.file}: the pose layer found too few usable points (ok=False)"
            )
        else:
            j = position[k]
            inlier = bool(result.inliers[j])
            row.update(
                status="inlier" if inlier else "rejected",
                message=""
                if inlier
                else f"{est.file}: disagrees with the aggregate beyond the robust threshold",
            )
        row.update(_pose_columns("start_", est.T_start))
        row.update(_pose_columns("", est.T_pred))
        row.update(_correction_columns(est.T_start, est.T_pred))
        row.update(
            {
                f"T_{r}{c}": (repr(float(est.T_pred[r, c])) if est.T_pred is not None else "")
                for r in range(3)
                for c in range(4)
            }
        )
        row.update(
            mean_sigma_px=repr(est.mean_sigma_px) if est.T_pred is not None else "",
            rms_px=repr(est.rms_px) if est.T_pred is not None else "",
            kept_points=est.kept_points if est.T_pred is not None else "",
            ok=int(est.ok) if est.T_pred is not None else "",
            weight=repr(float(weights[k]) / total) if est.T_pred is not None else "",
        )
        if k in position:
            j = position[k]
            row.update(
                distance_cm=repr(float(result.residuals[j]) * 100),
                residual_cm=repr(float(result.translation_residuals[j]) * 100),
                residual_deg=repr(math.degrees(float(result.rotation_residuals[j]))),
            )
        else:
            row.update(distance_cm="", residual_cm="", residual_deg="")
        if truth:
            T_truth = truth.get(est.index)
            start_err = (
                _errors(est.T_start, T_truth) if T_truth is not None and est.T_start is not None else {}
            )
            err = _errors(est.T_pred, T_truth) if T_truth is not None and est.T_pred is not None else {}
            row.update({f"start_{c}": repr(start_err[c]) if start_err else "" for c in ("E_t", "E_r")})
            row.update({c: repr(err[c]) if err else "" for c in ERROR_COLUMNS})
        rows.append(row)
    return rows


def _mean_errors(T: np.ndarray | dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> dict[str, float]:
    """Errors of ``T`` (one extrinsic, or one per frame) against every frame's truth, averaged."""
    per = [
        _errors(T[i] if isinstance(T, dict) else T, T_truth)
        for i, T_truth in truth.items()
        if not isinstance(T, dict) or i in T
    ]
    return {k: float(np.mean([p[k] for p in per])) for k in ERROR_KEYS} if per else {}


def write_frames_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    columns: list[str] = []
    for row in rows:
        columns.extend(c for c in row if c not in columns)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    return path


def _pick_overlays(rows: list[dict[str, Any]], count: int) -> list[dict[str, Any]]:
    """Best and median frame by weight and the worst rejected (else the lowest weight), then more, ``count`` in all."""
    processed = sorted(
        (r for r in rows if r["status"] in ("inlier", "rejected")), key=lambda r: -float(r["weight"])
    )
    if not processed or count == 0:
        return []
    rejected = [r for r in processed if r["status"] == "rejected"]
    picks = [processed[0], processed[len(processed) // 2], (rejected or processed)[-1]]
    step = max(1, len(processed) // max(count, 1))
    picks += processed[::step]
    chosen, seen = [], set()
    for r in picks:
        if r["index"] not in seen:
            chosen.append(r)
            seen.add(r["index"])
    return chosen[:count]


@dataclass
class StartPolicy:
    """Where round 1 starts and what counts as ground truth.

    - ``--initial``: every frame starts there;
    - else the data's own calibration, moved by ``--perturb`` when given (``T @ inv(dT)``).

    Ground truth: ``--ground-truth``; else the data's own calibration for KITTI data, and for
    a rig folder only with ``--perturb`` (then ``calib.yaml`` is the known answer).
    """

    initial: np.ndarray | None
    dT_inv: np.ndarray | None
    reference: np.ndarray | None
    truth_is_source: bool

    @classmethod
    def from_args(cls, args: argparse.Namespace, kind: str, camera: str) -> StartPolicy:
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


def aggregate_round(estimates: list[FrameEstimate], data: str):
    """Quality weights and the robust mean of one round's estimates.

    Returns:
        ``(weights (len(estimates),), positions of the frames used, RobustMean)``.
    """
    predicted = [k for k, e in enumerate(estimates) if e.T_pred is not None]
    if not predicted:
        reasons = "; ".join(e.skipped or "" for e in estimates[:3])
        raise CalibrateError(f"--data {data}: no frame could be calibrated ({reasons})")
    weights = np.zeros(len(estimates))
    weights[predicted] = quality_weights(
        torch.tensor([estimates[k].mean_sigma_px for k in predicted], dtype=torch.float64),
        torch.tensor([estimates[k].rms_px for k in predicted], dtype=torch.float64),
        torch.tensor([estimates[k].kept_points for k in predicted]),
        torch.tensor([estimates[k].ok for k in predicted]),
    ).numpy()
    used = [k for k in predicted if weights[k] > 0]
    if not used:
        raise CalibrateError(f"--data {data}: the pose layer failed on every frame (too few usable points)")
    transforms = torch.as_tensor(np.stack([estimates[k].T_pred for k in used]))
    return weights, used, robust_se3_mean(transforms, torch.as_tensor(weights[used]))


def run(args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """Everything after argument parsing; raises :class:`CalibrateError` / ``DataError`` on bad input.

    ``--out`` appears complete at the end, or is left as it was (error, interrupt).
    """
    _check_counts(args)
    output = OutputFolder(args.out, args.overwrite)
    try:
        summary = _calibrate_into(output.staging, args, argv)
        summary["paths"] = output.publish(summary["paths"])
    except BaseException:
        output.discard()
        raise
    return summary


def _calibrate_into(out: Path, args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """The whole calibration, its files written into the (staging) folder ``out``."""
    device = _device(args.device)
    module = checkpoint = None
    try:
        methods = round_methods(resolve_method(args.method, args.ckpt), args.iterations)
        if "dxq" in methods:
            module, checkpoint = load_model(args.ckpt, device)
    except ValueError as err:
        raise CalibrateError(str(err)) from None
    source, kind, camera = open_source(args)
    indices = select_frames(len(source), args.frames)
    image_size = (
        network_image_size(args, module, checkpoint, source, indices) if module else frame_image_size(source, indices)
    )
    if module is not None:
        args.batch_size = fit_to_memory(module, image_size, args.batch_size, device, args.memory_limit_gb)
    policy = StartPolicy.from_args(args, kind, camera)

    truth: dict[int, np.ndarray] = {}
    first_starts: dict[int, np.ndarray] = {}
    rows: list[dict[str, Any]] = []
    rounds: list[dict[str, Any]] = []
    warned: set[str] = set()
    image_check: ImageCheck | None = None
    start = policy.start
    for r, round_method in enumerate(methods, start=1):
        direct = direct_round(source, indices, start, args.estimate, args.min_points, args.data) if round_method == "mi" else None
        estimates = direct.estimates if direct else estimate_frames(
            module, source, indices, start, image_size, batch_size=args.batch_size,
            min_points=args.min_points, max_points=args.max_points, progress=not args.no_progress,
            description=f"round {r}/{args.iterations}",
        )  # fmt: skip
        for est in estimates:
            if est.skipped and est.skipped not in warned:
                warned.add(est.skipped)
                sys.stderr.write(f"dxq calibrate: warning: {est.skipped}\n")
            if (T_truth := policy.truth(est)) is not None:
                truth[est.index] = T_truth
            if r == 1 and est.T_start is not None:
                first_starts[est.index] = est.T_start
        if r == 1 and direct is None:
            image_check = _image_check(args, module, source, policy.start, image_size, estimates)
            if image_check is not None and image_check.passed is False:
                sys.stderr.write(f"dxq calibrate: warning: {image_check.message}\n")
        weights, used, result = (direct.weights, direct.used, direct.mean) if direct else aggregate_round(estimates, args.data)
        mean = result.mean.numpy()
        rows += round_rows(r, estimates, weights, result, used, truth)
        t, rpy = translation_and_rpy(mean)
        rounds.append(
            {
                "round": r,
                "frames_used": len(used),
                "inliers": int(result.inliers.sum()),
                "threshold_cm": result.threshold * 100,
                "translation_m": t,
                **rotation_fields(mean),
                "rotation_rpy_deg": rpy,
                "correction_from_initial": correction_fields(next(iter(first_starts.values()), mean), mean),
                "T": mean,
                "errors": _mean_errors(mean, truth) if truth else {},
                "skipped": sum(e.skipped is not None for e in estimates),
            }
        )
        start = lambda index, frame, T=mean: T  # every frame restarts from the aggregate

    summary = _summary(args, argv, kind, camera, image_size, len(indices), rows, rounds, truth, first_starts)
    summary["image_check"] = None if image_check is None else image_check.as_dict()
    paths = _write_outputs(out, summary, rows)
    overlays = []
    last = [row for row in rows if row["round"] == len(methods)]
    for row in _pick_overlays(last, args.overlays if module else 0):
        i = int(row["index"])
        T_first = first_starts.get(i, summary["initial"]["T"])
        sample, _ = prepare_sample(
            source, i, lambda index, frame, T=T_first: T, image_size, args.min_points, args.max_points
        )
        if sample is not None:
            overlays.append((str(row["frame_id"]), frame_views(module, sample, mean, truth.get(i))))
    paths.append(write_report(out, summary, rows, overlays))
    if direct is not None:  # the direct fit's per-axis confidence: extrinsic.yaml, report, terminal
        append_to_outputs(out, direct.result)
        summary["direct_lines"] = confidence_lines(direct.result)
    summary["paths"] = paths
    return summary


def _image_check(args, module, source, start, image_size, estimates) -> ImageCheck | None:
    """The image-swap check (``calibration.image_check``) on up to ``--image-check-frames`` frames of round 1."""
    if args.image_check_frames <= 0:
        return None
    done = [e for e in estimates if e.T_pred is not None]
    if len(done) > args.image_check_frames:
        done = [done[i] for i in select_frames(len(done), args.image_check_frames)]
    samples, T_own = [], []
    for est in done:
        sample, _ = prepare_sample(source, est.index, start, image_size, args.min_points, args.max_points)
        if sample is not None:
            samples.append(sample)
            T_own.append(est.T_pred)
    with torch.no_grad():
        return image_swap_check(module, samples, T_own, args.batch_size)


def _summary(
    args, argv, kind, camera, image_size, n_frames, rows, rounds, truth, first_starts
) -> dict[str, Any]:
    """What the report, ``extrinsic.yaml`` and the printed lines say."""
    last = [row for row in rows if row["round"] == len(rounds)]
    mean = rounds[-1]["T"]
    T_initial = next(iter(first_starts.values())) if first_starts else mean
    summary: dict[str, Any] = {
        "command": "dxq calibrate " + " ".join(shlex.quote(a) for a in argv),
        "checkpoint": str(args.ckpt) if args.ckpt else "none (--method mi)",
        "data": f"{args.data} ({kind}, camera {camera})",
        "data_path": str(args.data),
        "kind": kind,
        "camera": camera,
        "image_size": list(image_size),
        "frames_total": n_frames,
        "frames_used": rounds[-1]["inliers"],
        "frames_skipped": sum(row["status"] in ("skipped", "failed") for row in last),
        "frames_rejected": sum(row["status"] == "rejected" for row in last),
        "rounds": rounds,
        "has_truth": bool(truth),
    }
    for name, T in (("initial", T_initial), ("final", mean)):
        t, rpy = translation_and_rpy(T)
        summary[name] = {"T": T, "translation_m": t, **rotation_fields(T), "rotation_rpy_deg": rpy}
    summary["correction"] = correction_fields(T_initial, mean)
    if truth:
        summary["initial_errors"] = _mean_errors(first_starts, truth)
        summary["final_errors"] = _mean_errors(mean, truth)
    return summary


def _write_outputs(out: Path, summary: dict[str, Any], rows: list[dict[str, Any]]) -> list[Path]:
    """``extrinsic.yaml``, ``extrinsic_kitti.txt`` and ``frames.csv``."""
    mean = summary["final"]["T"]
    extra: dict[str, Any] = {
        "camera": summary["camera"],
        "data": summary["data_path"],
        "kind": summary["kind"],
        "checkpoint": summary["checkpoint"],
        "image_size": summary["image_size"],
        "frames": {k: summary[f"frames_{k}"] for k in ("total", "used", "rejected", "skipped")},
        "initial": {
            "T_cam_lidar": summary["initial"]["T"].tolist(),
            **{k: v for k, v in summary["initial"].items() if k != "T"},
        },
        "rounds": [
            {k: v for k, v in rd.items() if k != "T"} | {"T_cam_lidar": rd["T"].tolist()}
            for rd in summary["rounds"]
        ],
    }
    if summary.get("image_check") is not None:
        extra["image_check"] = summary["image_check"]
    if summary["has_truth"]:
        extra["errors"] = {
            "initial": summary["initial_errors"],
            "final": summary["final_errors"],
            "units": "E_t, E_x, E_y, E_z in cm; E_r, E_roll, E_pitch, E_yaw, geodesic_deg in degrees",
        }
    return [
        write_extrinsic_yaml(out / "extrinsic.yaml", mean, extra, T_initial=summary["initial"]["T"]),
        write_kitti_tr(out / "extrinsic_kitti.txt", mean),
        write_frames_csv(out / "frames.csv", rows),
    ]


def _print_summary(summary: dict[str, Any]) -> None:
    def pose(e: dict[str, Any]) -> str:
        t, q = e["translation_m"], e["rotation_quaternion_wxyz"]
        return f"t = [{', '.join(f'{v:+.4f}' for v in t)}] m, q(wxyz) = [{', '.join(f'{v:+.5f}' for v in q)}]"

    print(
        f"dxq calibrate: {summary['frames_used']} of {summary['frames_total']} frames used "
        f"({summary['frames_rejected']} rejected, {summary['frames_skipped']} skipped), {len(summary['rounds'])} round(s)"
    )
    print(f"  initial {pose(summary['initial'])}")
    print(f"  final   {pose(summary['final'])}")
    c = summary["correction"]
    print(
        f"  correction inv(initial) @ final: t = [{', '.join(f'{v:+.4f}' for v in c['translation_m'])}] m, "
        f"rpy = [{', '.join(f'{v:+.3f}' for v in c['rotation_rpy_deg'])}] deg ({c['angle_deg']:.3f} deg)"
    )
    if summary["has_truth"]:
        a, b = summary["initial_errors"], summary["final_errors"]
        print(
            f"  error vs ground truth: E_t {a['E_t']:.2f} -> {b['E_t']:.2f} cm, E_r {a['E_r']:.3f} -> {b['E_r']:.3f} deg"
        )
    check = summary.get("image_check")
    if check is not None:
        verdict = {True: "passed", False: "FAILED", None: "not testable"}[check["passed"]]
        print(f"  image check {verdict}: {check['message']}")
    for line in summary.get("direct_lines", []):
        print(f"  {line}")
    print(f"  {kitti_tr_line(summary['final']['T'])}")
    print("  written: " + ", ".join(str(p) for p in summary["paths"]))


def calibrate_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dxq calibrate``; returns the exit code (0 success, 2 bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help (0) or a usage error (2, already printed)
        return int(exit_.code or 0)
    threads = torch.get_num_threads()
    try:
        if args.threads is not None and args.threads >= 1:
            torch.set_num_threads(args.threads)
        summary = run(args, argv)
    except (CalibrateError, DataError) as err:
        sys.stderr.write(f"dxq calibrate: error: {err}\n")
        return 2
    except OSError as err:  # e.g. the disk filled up or --out turned read-only while writing
        where = err.filename or args.out
        message = f"{where}: {err.strerror or err}; --out {args.out} left as it was"
        sys.stderr.write(f"dxq calibrate: error: {message}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"dxq calibrate: interrupted; --out {args.out} left as it was\n")
        return 130
    finally:
        torch.set_num_threads(threads)  # calibrate_main may be called from a longer-lived process
    _print_summary(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(calibrate_main())
