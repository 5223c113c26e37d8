"""The ``dxq calibrate`` report: one HTML page with its figures as PNG files beside it.

``report.html`` references ``figures/*.png`` by relative path, so the output folder can be
zipped, mailed or opened straight from disk. Figures:

- ``overlay_<k>.png``: for a few frames, the LiDAR points projected with the initial and
  the calibrated extrinsic (and the ground truth when known), coloured by inverse depth;
  the network's per-point uncertainty (points the gate kept drawn large, gated-out ones
  small) and its dense uncertainty map;
- ``quality.png``: per-frame quality (uncertainty, reprojection RMS, kept points, weight,
  distance from the aggregate with the rejection threshold);
- ``error_vs_quality.png`` (ground truth only): per-frame error against the quality numbers.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dxq_lightning.calibration.visualize import colorize, label, overlay_points, stack_panels

FIGURES = "figures"


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """Write an ``(H, W, 3)`` uint8 RGB image as PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write the PNG")
    return path


def overlay_panel(views: dict[str, np.ndarray]) -> np.ndarray:
    """Rows: before, after[, ground truth], uncertainty at the points, dense uncertainty map
    (the two uncertainty rows only when ``views`` has the network's ``sigma``).

    Args:
        views: from :func:`~dxq_lightning.calibration.estimate.frame_views`.

    Returns:
        ``(R * H, W, 3)`` uint8 RGB.
    """
    image = views["image"]
    inv_depth = views["inverse_depth"]
    front = views["in_front"]
    finite = inv_depth[front]
    vmin, vmax = (
        (float(np.percentile(finite, 2)), float(np.percentile(finite, 98))) if finite.size else (0.0, 1.0)
    )

    def draw(uv: np.ndarray, text: str) -> np.ndarray:
        return label(overlay_points(image, uv[front], inv_depth[front], vmin=vmin, vmax=vmax), text)

    rows = [draw(views["uv_before"], "before (initial)"), draw(views["uv_after"], "after (calibrated)")]
    if "uv_truth" in views:
        rows.append(draw(views["uv_truth"], "ground truth"))
    if "sigma" not in views:  # a direct (--method mi) round has no network uncertainty
        return stack_panels(rows)
    log_sigma = np.log(np.clip(views["sigma"], 1e-6, None))
    vis, kept = views["visible"], views["kept"]
    lo, hi = (
        (float(np.percentile(log_sigma[vis], 2)), float(np.percentile(log_sigma[vis], 98)))
        if vis.any()
        else (0, 1)
    )
    sparse = overlay_points(
        image, views["uv_before"][vis & ~kept], log_sigma[vis & ~kept], radius=0, vmin=lo, vmax=hi
    )
    sparse = overlay_points(
        sparse, views["uv_before"][kept], log_sigma[kept], radius=1, vmin=lo, vmax=hi, dim=1.0
    )
    rows.append(label(sparse, "uncertainty (red = high, large = kept)"))
    dense = colorize(np.log(np.clip(views["sigma_map"], 1e-6, None)))
    rows.append(label(dense, "dense uncertainty log(sigma)"))
    return stack_panels(rows)


def _rows_of_round(rows: Sequence[dict[str, Any]], round_number: int) -> list[dict[str, Any]]:
    return [r for r in rows if int(r["round"]) == round_number]


def quality_chart(rows: Sequence[dict[str, Any]], path: Path, threshold_cm: float | None) -> Path:
    """Per-frame quality of one round: sigma, RMS, kept points, weight, distance from the mean.

    Args:
        rows: the ``frames.csv`` rows of one round.
        path: the PNG to write.
        threshold_cm: the aggregate's rejection threshold (cm), drawn on the distance panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(rows))
    get = lambda key: np.array([_float(r[key]) for r in rows])
    status = [r["status"] for r in rows]
    colours = ["tab:blue" if s == "inlier" else "tab:red" if s == "rejected" else "lightgrey" for s in status]
    fig, axes = plt.subplots(4, 1, figsize=(max(6.0, 0.35 * len(rows) + 2), 9), sharex=True)
    axes[0].plot(x, get("mean_sigma_px"), "o-", label="mean sigma of kept points")
    axes[0].plot(x, get("rms_px"), "s-", label="reprojection RMS")
    axes[0].set_ylabel("pixels")
    axes[0].legend(fontsize=8)
    axes[1].bar(x, get("kept_points"), color=colours)
    axes[1].set_ylabel("kept points")
    axes[2].bar(x, get("weight"), color=colours)
    axes[2].set_ylabel("weight (sum 1)")
    axes[3].bar(x, get("distance_cm"), color=colours)
    if threshold_cm is not None and math.isfinite(threshold_cm):
        axes[3].axhline(threshold_cm, color="tab:red", ls="--", label="rejection threshold")
        axes[3].legend(fontsize=8)
    axes[3].set_ylabel("distance from\naggregate (cm)")
    axes[3].set_xticks(x)
    axes[3].set_xticklabels([str(r["frame_id"]).split("/")[-1] for r in rows], rotation=90, fontsize=7)
    axes[0].set_title("per-frame quality (blue: used, red: rejected, grey: skipped)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def error_vs_quality_plot(rows: Sequence[dict[str, Any]], path: Path, final_errors: dict[str, float]) -> Path:
    """Per-frame errors against ground truth versus the model's uncertainty and the weight.

    Args:
        rows: the ``frames.csv`` rows of one round (with ``E_t``/``E_r`` columns).
        path: the PNG to write.
        final_errors: ``E_t`` (cm) and ``E_r`` (deg) of the aggregated extrinsic, drawn as lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    used = [r for r in rows if r["status"] in ("inlier", "rejected")]
    get = lambda key: np.array([_float(r[key]) for r in used])
    inlier = np.array([r["status"] == "inlier" for r in used], dtype=bool)
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
    for col, (quality, xlabel) in enumerate(
        [("mean_sigma_px", "mean sigma of kept points (px)"), ("weight", "weight")]
    ):
        q = get(quality)
        for row, (error, ylabel) in enumerate(
            [("E_t", "translation error E_t (cm)"), ("E_r", "rotation error E_r (deg)")]
        ):
            ax = axes[row, col]
            e = get(error)
            ax.scatter(q[inlier], e[inlier], c="tab:blue", label="used")
            ax.scatter(q[~inlier], e[~inlier], c="tab:red", marker="x", label="rejected")
            if math.isfinite(final_errors.get(error, math.nan)):
                ax.axhline(final_errors[error], color="k", ls="--", label="aggregate")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if row == 0 and col == 0:
                ax.legend(fontsize=8)
    fig.suptitle("per-frame error vs quality (a useful uncertainty rises with the error)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _table(header: Sequence[str], body: Sequence[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "" if not math.isfinite(v) else f"{v:.4g}"
        return html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    rows = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in body)
    return f"<table><tr>{head}</tr>{rows}</table>"


STYLE = (
    "body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0;font-size:90%}td,th{border:1px solid #ccc;padding:3px 7px}"
    "th{background:#eee}img{max-width:100%;border:1px solid #ccc}.note{color:#555}.warn{color:#a00;font-weight:bold}"
)


def write_report(
    out_dir: str | Path,
    summary: dict[str, Any],
    rows: Sequence[dict[str, Any]],
    overlays: Sequence[tuple[str, dict[str, np.ndarray]]],
) -> Path:
    """Write ``report.html`` and ``figures/*.png`` into ``out_dir``.

    Args:
        out_dir: the output folder.
        summary: what ``dxq calibrate`` computed: ``command``, ``checkpoint``, ``data``,
            ``image_size``, ``initial`` / ``final`` (``{"T", "translation_m",
            "rotation_quaternion_wxyz", "rotation_vector_deg"}``), ``correction`` (from
            :func:`~dxq_lightning.calibration.extrinsic_io.correction_fields`), ``rounds`` (list of
            per-round dicts with ``correction_from_initial``), ``has_truth``, and with ground truth
            ``initial_errors`` / ``final_errors`` (``E_t`` cm, ``E_r`` deg ...).
        rows: the ``frames.csv`` rows (every round).
        overlays: ``(title, views)`` of the frames to draw.

    Returns:
        The path of ``report.html``.
    """
    out = Path(out_dir)
    figures = out / FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    rounds = summary["rounds"]
    last = _rows_of_round(rows, len(rounds))
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>dxq calibrate report</title><style>{STYLE}</style></head><body>"
    ]
    parts.append("<h1>LiDAR-camera calibration report</h1>")
    parts.append(f"<p class='note'><code>{html.escape(summary['command'])}</code></p>")
    frames = (
        f"{summary['frames_used']} used of {summary['frames_total']} "
        f"({summary['frames_skipped']} skipped, {summary['frames_rejected']} rejected as outliers)"
    )
    parts.append(
        _table(
            ["", "value"],
            [
                ["checkpoint", summary["checkpoint"]],
                ["data", summary["data"]],
                ["network image size (H x W)", f"{summary['image_size'][0]} x {summary['image_size'][1]}"],
                ["frames", frames],
                ["rounds", len(rounds)],
            ],
        )
    )

    parts.append("<h2>Result</h2>")
    body = []
    for name in ("initial", "final"):
        e = summary[name]
        body.append([name, *e["translation_m"], *e["rotation_quaternion_wxyz"]])
    parts.append(_table(["extrinsic", "x (m)", "y (m)", "z (m)", "qw", "qx", "qy", "qz"], body))
    c = summary["correction"]
    parts.append(
        "<p>Correction <code>inv(initial) @ final</code> (small angles, well conditioned whatever the "
        "rig's orientation; the 4x4 matrix in <code>extrinsic.yaml</code> is the source of truth):</p>"
    )
    parts.append(
        _table(
            ["", "x (m)", "y (m)", "z (m)", "roll (deg)", "pitch (deg)", "yaw (deg)", "angle (deg)"],
            [["correction", *c["translation_m"], *c["rotation_rpy_deg"], c["angle_deg"]]],
        )
    )
    check = summary.get("image_check")
    if check is not None:
        verdict = {True: "passed", False: "FAILED", None: "not testable"}[check["passed"]]
        css = "warn" if check["passed"] is False else "note"
        parts.append(
            f"<p class='{css}'><b>Image-swap check {verdict}</b> ({check['frames']} frames): "
            f"{html.escape(check['message'])}.</p>"
        )
    if summary.get("has_truth"):
        keys = ["E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw"]
        body = [[name, *[summary[f"{name}_errors"][k] for k in keys]] for name in ("initial", "final")]
        parts.append("<p>Errors against the ground truth (cm / degrees, the paper's metrics):</p>")
        parts.append(_table(["", *keys], body))
    body = [
        [r["round"], r["frames_used"], r["inliers"], f"{r['threshold_cm']:.3g}",
         *r["correction_from_initial"]["translation_m"], *r["correction_from_initial"]["rotation_rpy_deg"],
         *([r["errors"]["E_t"], r["errors"]["E_r"]] if summary.get("has_truth") else [])]
        for r in rounds
    ]  # fmt: skip
    header = [
        "round",
        "frames",
        "inliers",
        "threshold (cm)",
        "dx (m)",
        "dy (m)",
        "dz (m)",
        "droll (deg)",
        "dpitch (deg)",
        "dyaw (deg)",
    ]
    parts.append("<h3>Rounds</h3>")
    parts.append("<p class='note'>Each round's aggregate as a correction of the initial extrinsic.</p>")
    parts.append(_table(header + (["E_t (cm)", "E_r (deg)"] if summary.get("has_truth") else []), body))

    if overlays:
        parts.append("<h2>Before / after</h2>")
        parts.append(
            "<p class='note'>Points coloured by inverse depth (red = near). Well calibrated, depth edges "
            "follow image edges. The uncertainty rows (DXQ-Net only) show where the network trusts its "
            "flow: the pose comes from the large dots only.</p>"
        )
        for k, (title, views) in enumerate(overlays):
            name = f"overlay_{k}.png"
            write_png(figures / name, overlay_panel(views))
            parts.append(
                f"<h3>{html.escape(title)}</h3><img src='{FIGURES}/{name}' alt='{html.escape(title)}'>"
            )

    parts.append("<h2>Per-frame quality</h2>")
    quality_chart(last, figures / "quality.png", rounds[-1]["threshold_cm"])
    parts.append(f"<img src='{FIGURES}/quality.png' alt='per-frame quality'>")
    parts.append(
        "<p class='note'>sigma: the network's predicted pixel error of the points it kept; RMS: how "
        "well those points fit one rigid motion; weight ~ kept points / (sigma^2 + RMS^2). Frames far "
        "from the aggregate (beyond median + 3 MAD) are rejected.</p>"
    )
    if summary.get("has_truth"):
        error_vs_quality_plot(last, figures / "error_vs_quality.png", summary["final_errors"])
        parts.append("<h2>Error vs quality</h2>")
        parts.append(f"<img src='{FIGURES}/error_vs_quality.png' alt='error vs quality'>")

    parts.append(f"<h2>Frames (round {len(rounds)})</h2>")
    cols = [
        "frame_id",
        "status",
        "mean_sigma_px",
        "rms_px",
        "kept_points",
        "weight",
        "distance_cm",
        "residual_cm",
        "residual_deg",
    ]
    cols += ["E_t", "E_r"] if summary.get("has_truth") else []
    parts.append(
        _table(
            cols,
            [[r.get(c, "") if c in ("frame_id", "status") else _float(r.get(c)) for c in cols] for r in last],
        )
    )
    skipped = [r for r in last if r["status"] == "skipped"]
    if skipped:
        parts.append("<h3>Skipped frames</h3><ul>")
        parts.extend(f"<li>{html.escape(r['message'])}</li>" for r in skipped)
        parts.append("</ul>")
    parts.append("</body></html>")
    path = out / "report.html"
    path.write_text("\n".join(parts))
    return path


__all__ = ["error_vs_quality_plot", "overlay_panel", "quality_chart", "write_png", "write_report"]
