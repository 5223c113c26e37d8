"""What ``dxq calibrate`` writes: the ``--out`` folder, the ``frames.csv`` rows and the summary.

``frames.csv`` has one row per frame and round (status, pose, correction, quality, weight, distance
to the aggregate and, with a ground truth, the errors); the summary feeds ``extrinsic.yaml``, the
report and the printed lines (:class:`~dxq_lightning.calibration.summary.CalibrationSummary`).
:class:`OutputFolder` makes the folder appear complete or not at all.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dxq_lightning.calibration.estimate import FrameEstimate
from dxq_lightning.calibration.extrinsic_io import (
    correction_fields,
    kitti_tr_line,
    rotation_fields,
    write_extrinsic_yaml,
    write_kitti_tr,
)
from dxq_lightning.calibration.output_folder import OutputFolder
from dxq_lightning.geometry import ERROR_KEYS, calibration_error

if TYPE_CHECKING:
    from dxq_lightning.calibration.summary import CalibrationSummary

__all__ = [
    "ERROR_COLUMNS",
    "OutputFolder",
    "mean_errors",
    "pick_overlays",
    "quality_lines",
    "round_rows",
    "summary_lines",
    "write_frames_csv",
    "write_outputs",
]

ERROR_COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")
"""Ground-truth error columns of ``frames.csv`` (cm and degrees), the paper's metrics."""


# -- frames.csv ------------------------------------------------------------------------------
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
    refused: dict[int, str] | None = None,
) -> list[dict[str, Any]]:
    """The ``frames.csv`` rows of one round; ``refused``: ``{position: why}`` of the estimates beyond ``--max_correction``."""
    position = {k: j for j, k in enumerate(used)}
    refused = refused or {}
    total = float(weights.sum()) or 1.0
    rows = []
    for k, est in enumerate(estimates):
        row: dict[str, Any] = {"round": round_number, "index": est.index, "frame_id": est.frame_id}
        if est.skipped is not None:
            row.update(status="skipped", message=est.skipped)
        elif k in refused:
            row.update(status="failed", message=refused[k])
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


def mean_errors(T: np.ndarray | dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> dict[str, float]:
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


def pick_overlays(rows: list[dict[str, Any]], count: int) -> list[dict[str, Any]]:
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


def write_outputs(out: Path, summary: CalibrationSummary, rows: list[dict[str, Any]]) -> list[Path]:
    """``extrinsic.yaml``, ``extrinsic_kitti.txt`` and ``frames.csv``."""
    mean = summary.final.T
    extra: dict[str, Any] = {
        "camera": summary.camera,
        "data": summary.data_path,
        "kind": summary.kind,
        "checkpoint": summary.checkpoint,
        "image_size": summary.image_size,
        "frames": {k: getattr(summary, f"frames_{k}") for k in ("total", "used", "rejected", "skipped")},
        "initial": {"T_cam_lidar": summary.initial.T.tolist(), **summary.initial.fields()},
        "rounds": [rd.yaml_fields() for rd in summary.rounds],
    }
    if summary.image_check is not None:
        extra["image_check"] = summary.image_check
    if summary.quality_evidence is not None:
        extra["quality_evidence"] = summary.quality_evidence
    if summary.has_truth:
        extra["errors"] = {
            "initial": summary.initial_errors,
            "final": summary.final_errors,
            "units": "E_t, E_x, E_y, E_z in cm; E_r, E_roll, E_pitch, E_yaw, geodesic_deg in degrees",
        }
    quality = summary.quality
    paths = [write_extrinsic_yaml(out / "extrinsic.yaml", mean, extra, T_initial=summary.initial.T, quality=quality)]
    if not summary.failed:  # a KITTI line has no room for a verdict
        paths.append(write_kitti_tr(out / "extrinsic_kitti.txt", mean))
    return paths + [write_frames_csv(out / "frames.csv", rows)]


def summary_lines(summary: CalibrationSummary) -> list[str]:
    """The lines ``dxq calibrate`` prints at the end."""

    def pose(e) -> str:
        t, q = e.translation_m, e.rotation_quaternion_wxyz
        return f"t = [{', '.join(f'{v:+.4f}' for v in t)}] m, q(wxyz) = [{', '.join(f'{v:+.5f}' for v in q)}]"

    lines = [
        f"dxq calibrate: {summary.frames_used} of {summary.frames_total} frames used "
        f"({summary.frames_rejected} rejected, {summary.frames_skipped} skipped"
        + (f", {summary.frames_refused} of them refused beyond --max_correction" if summary.frames_refused else "")
        + f"), {len(summary.rounds)} round(s)",
        f"  initial {pose(summary.initial)}",
        f"  final   {pose(summary.final)}",
    ]
    c = summary.correction
    lines.append(
        f"  correction inv(initial) @ final: t = [{', '.join(f'{v:+.4f}' for v in c['translation_m'])}] m, "
        f"rpy = [{', '.join(f'{v:+.3f}' for v in c['rotation_rpy_deg'])}] deg ({c['angle_deg']:.3f} deg)"
    )
    if summary.has_truth:
        a, b = summary.initial_errors, summary.final_errors
        lines.append(
            f"  error vs ground truth: E_t {a['E_t']:.2f} -> {b['E_t']:.2f} cm, E_r {a['E_r']:.3f} -> {b['E_r']:.3f} deg"
        )
    check = summary.image_check
    if check is not None:
        verdict = {True: "passed", False: "FAILED", None: "not testable"}[check["passed"]]
        lines.append(f"  image check {verdict}: {check['message']}")
    for line in summary.direct_lines:
        lines.append(f"  {line}")
    lines += quality_lines(summary.quality)
    if not summary.failed:
        lines.append(f"  {kitti_tr_line(summary.final.T)}")
    lines.append("  written: " + ", ".join(str(p) for p in summary.paths))
    return lines


def quality_lines(quality: dict[str, Any] | None) -> list[str]:
    """The verdict, the 95 % half-widths and the reasons, as printed (none without a ``quality`` block)."""
    if quality is None:
        return []
    u = quality["uncertainty_95"]
    cells = ", ".join(f"{k.rsplit('_', 1)[0]} +-{v:.2f} {k.rsplit('_', 1)[1]}" for k, v in u.items())
    lines = [f"  quality: {quality['verdict'].upper()}; 95 % half-width per axis: {cells}"]
    lines += [f"    {r['code']}: {r['message']}" for r in quality["reasons"]]
    if quality["verdict"] == "failed":
        lines.append("  the result is NOT a calibration: extrinsic.yaml holds it under 'rejected' (exit code 3)")
    return lines
