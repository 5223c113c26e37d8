"""The ``dxq calibrate`` report: one HTML page with its figures as PNG files beside it.

``report.html`` references ``figures/*.png`` by relative path, so the output folder can be
zipped, mailed or opened straight from disk. At the top, the verdict and the 95 % uncertainty
(when the summary has ``quality``); then the result, and for a few frames (all at the camera's
full resolution, judged without a ground truth):

- ``overlay_<k>.png``: the scan under the start and the result (and the ground truth when known),
  small points coloured by depth, with the colour bar (:mod:`~dxq_lightning.calibration.overlay`);
- ``edges_<k>.png``: image edges against the scan's depth edges, before and after
  (:mod:`~dxq_lightning.calibration.edge_view`);
- ``crops_<k>.png``: 4x crops where the correction moves the points most
  (:mod:`~dxq_lightning.calibration.zoom_crops`);
- ``uncertainty_<k>.png`` (the model only): its per-point and dense uncertainty
  (:mod:`~dxq_lightning.calibration.uncertainty_view`).

Per frame: ``edge_agreement.png`` (every method), and for a last round by the model ``quality.png``
and, with a ground truth, ``error_vs_quality.png`` (:mod:`~dxq_lightning.calibration.report_charts`).
A direct (``mi``) round has no sigma, weights or per-frame poses of its own: its text and table say
what it has instead.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from dxq_lightning.calibration.edge_view import NEAR_EDGE_PX, edge_figure
from dxq_lightning.calibration.frame_drawing import FrameDrawing
from dxq_lightning.calibration.overlay import overlay_figure
from dxq_lightning.calibration.report_charts import edge_agreement_chart, error_vs_quality_plot, quality_chart
from dxq_lightning.calibration.uncertainty_view import uncertainty_figure
from dxq_lightning.calibration.verdict_banner import BANNER_STYLE, verdict_banner
from dxq_lightning.calibration.zoom_crops import ZOOM, crops_figure

if TYPE_CHECKING:
    from dxq_lightning.calibration.summary import CalibrationSummary

FIGURES = "figures"
METHOD_NAMES = {"dxq": "DXQ-Net (the learned model)", "mi": "direct mutual information + edges (no model)"}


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


def _rows_of_round(rows: Sequence[dict[str, Any]], round_number: int) -> list[dict[str, Any]]:
    return [r for r in rows if int(r["round"]) == round_number]


def _table(header: Sequence[str], body: Sequence[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "" if not math.isfinite(v) else f"{v:.4g}"
        return html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    rows = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in body)
    return f"<table><tr>{head}</tr>{rows}</table>"


def _img(name: str, alt: str) -> str:
    return f"<img src='{FIGURES}/{name}' alt='{html.escape(alt)}'>"


STYLE = (
    "body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0;font-size:90%}td,th{border:1px solid #ccc;padding:3px 7px}"
    "th{background:#eee}img{max-width:100%;border:1px solid #ccc}.note{color:#555}.warn{color:#a00;font-weight:bold}"
    + BANNER_STYLE
)


def _methods_text(methods: Sequence[str]) -> str:
    names = [METHOD_NAMES.get(m, m) for m in methods]
    return ", then ".join(dict.fromkeys(names)) if names else ""


def _result_section(summary: CalibrationSummary) -> list[str]:
    """The result, the correction, the image-swap check, the errors (with a truth) and the rounds."""
    parts: list[str] = []
    rounds = summary.rounds
    parts.append("<h2>Result</h2>")
    body = []
    for name, e in (("initial", summary.initial), ("final", summary.final)):
        body.append([name, *e.translation_m, *e.rotation_quaternion_wxyz])
    parts.append(_table(["extrinsic", "x (m)", "y (m)", "z (m)", "qw", "qx", "qy", "qz"], body))
    c = summary.correction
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
    check = summary.image_check
    if check is not None:
        verdict = {True: "passed", False: "FAILED", None: "not testable"}[check["passed"]]
        css = "warn" if check["passed"] is False else "note"
        parts.append(
            f"<p class='{css}'><b>Image-swap check {verdict}</b> ({check['frames']} frames): "
            f"{html.escape(check['message'])}.</p>"
        )
    if summary.has_truth:
        keys = ["E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw"]
        errors = (("initial", summary.initial_errors), ("final", summary.final_errors))
        body = [[name, *[e[k] for k in keys]] for name, e in errors]
        parts.append("<p>Errors against the ground truth (cm / degrees, the paper's metrics):</p>")
        parts.append(_table(["", *keys], body))
    body = [
        [r.round, r.frames_used, r.inliers, f"{r.threshold_cm:.3g}",
         *r.correction_from_initial["translation_m"], *r.correction_from_initial["rotation_rpy_deg"],
         *([r.errors["E_t"], r.errors["E_r"]] if summary.has_truth else [])]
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
    parts.append(_table(header + (["E_t (cm)", "E_r (deg)"] if summary.has_truth else []), body))
    return parts


def _frame_section(figures: Path, k: int, drawing: FrameDrawing) -> list[str]:
    """The figures of one frame: overlay, edge view, crops[, the model's uncertainty]."""
    parts = [f"<h3>{html.escape(drawing.title)}</h3>"]
    overlay, (vmin, vmax) = overlay_figure(drawing)
    write_png(figures / f"overlay_{k}.png", overlay)
    parts.append(_img(f"overlay_{k}.png", f"{drawing.title}: overlay"))
    parts.append(f"<p class='note'>Depth colour range {vmin:g}-{vmax:g} m (the result's 2nd-98th percentile).</p>")
    edges, agreement = edge_figure(drawing)
    write_png(figures / f"edges_{k}.png", edges)
    parts.append(_img(f"edges_{k}.png", f"{drawing.title}: edges"))
    shares = ", ".join(
        f"{html.escape(title)} {100 * share:.0f} %" for title, share in agreement.items() if math.isfinite(share)
    )
    if shares:
        parts.append(f"<p class='note'>Depth edges within {NEAR_EDGE_PX:g} px of an image edge: {shares}.</p>")
    crops = crops_figure(drawing, (vmin, vmax))
    if crops is not None:
        write_png(figures / f"crops_{k}.png", crops)
        parts.append(_img(f"crops_{k}.png", f"{drawing.title}: zoomed crops"))
    if drawing.network is not None:
        write_png(figures / f"uncertainty_{k}.png", uncertainty_figure(drawing.network))
        parts.append(_img(f"uncertainty_{k}.png", f"{drawing.title}: the model's uncertainty"))
    return parts


FRAMES_NOTE = (
    "<p class='note'>All at the camera's own resolution. <b>Overlay</b>: points coloured by depth (colour bar "
    "below each); well calibrated, a change of colour (a depth edge) sits on the image's outline of the "
    "object: a pole, a car, a wall's corner. <b>Edges</b>: image edges (cyan) against the scan's depth "
    "discontinuities (magenta); after a good correction the magenta dots follow the cyan lines and more "
    "of them lie on one (the share is given for each panel; compare before with after, a busy image gives "
    f"a high share to any scatter). <b>Crops</b> ({ZOOM}x): where the correction moves the points most, "
    "before and after; the points should land on the edges they belong to after, not before.{model}</p>"
)
MODEL_NOTE = (
    " <b>Uncertainty</b> (the model only, at its input size): where the network trusts its flow; the pose "
    "comes from the large dots only."
)


def _per_frame_section(
    figures: Path, summary: CalibrationSummary, last: list[dict[str, Any]], method: str, agreements
) -> list[str]:
    """Per-frame charts and text for the last round's method (a direct round has no sigma)."""
    parts = ["<h2>Per-frame quality</h2>"]
    if agreements:
        edge_agreement_chart(agreements, figures / "edge_agreement.png")
        parts.append(_img("edge_agreement.png", "per-frame edge agreement"))
        parts.append(
            f"<p class='note'>Per frame (up to {len(agreements)}), the share of the scan's depth edges within "
            f"{NEAR_EDGE_PX:g} px of an image edge at the start and at the result: it should rise on most frames; "
            "a frame where it falls disagrees with the result (look at that frame).</p>"
        )
    if method == "mi":
        parts.append(
            "<p class='note'>The direct method fits one correction to all frames jointly (its objective and "
            "per-axis resolution are in the section below): there is no per-frame pose, uncertainty or weight "
            "to chart, every frame takes part with the same weight and none is rejected.</p>"
        )
        if summary.has_truth:
            parts.append(
                "<p class='note'>No error-vs-quality plot: with one joint correction every frame has the "
                "same error (the errors are in the table above).</p>"
            )
        return parts
    quality_chart(last, figures / "quality.png", summary.rounds[-1].threshold_cm)
    parts.append(_img("quality.png", "per-frame quality"))
    parts.append(
        "<p class='note'>sigma: the network's predicted pixel error of the points it kept; RMS: how "
        "well those points fit one rigid motion; weight ~ kept points / (sigma^2 + RMS^2). Frames far "
        "from the aggregate (beyond median + 3 MAD) are rejected.</p>"
    )
    if summary.has_truth:
        error_vs_quality_plot(last, figures / "error_vs_quality.png", summary.final_errors)
        parts.append("<h2>Error vs quality</h2>")
        parts.append(_img("error_vs_quality.png", "error vs quality"))
    return parts


def _frames_table(last: list[dict[str, Any]], method: str, has_truth: bool, agreements) -> list[str]:
    if method == "mi":
        cols = ["frame_id", "status", "kept_points"]
    else:
        cols = ["frame_id", "status", "mean_sigma_px", "rms_px", "kept_points", "weight", "distance_cm",
                "residual_cm", "residual_deg"]  # fmt: skip
    cols += ["E_t", "E_r"] if has_truth else []
    shares = {str(a[0]): a[1:] for a in agreements}
    header = cols + (["edges start (%)", "edges result (%)"] if shares else [])
    body = []
    for r in last:
        cells = [r.get(c, "") if c in ("frame_id", "status") else _float(r.get(c)) for c in cols]
        if shares:
            cells += [100 * v for v in shares.get(str(r["frame_id"]), (math.nan, math.nan))]
        body.append(cells)
    parts = [_table(header, body)]
    skipped = [r for r in last if r["status"] == "skipped"]
    if skipped:
        parts.append("<h3>Skipped frames</h3><ul>")
        parts.extend(f"<li>{html.escape(r['message'])}</li>" for r in skipped)
        parts.append("</ul>")
    return parts


def write_report(
    out_dir: str | Path,
    summary: CalibrationSummary,
    rows: Sequence[dict[str, Any]],
    drawings: Sequence[FrameDrawing],
    methods: Sequence[str] | None = None,
    agreements: Sequence[tuple[str, float, float]] = (),
) -> Path:
    """Write ``report.html`` and ``figures/*.png`` into ``out_dir``.

    Args:
        out_dir: the output folder.
        summary: what ``dxq calibrate`` computed
            (:class:`~dxq_lightning.calibration.summary.CalibrationSummary`); its ``quality``, when
            set, is the banner at the top (:mod:`~dxq_lightning.calibration.verdict_banner`).
        rows: the ``frames.csv`` rows (every round).
        drawings: the frames to draw (:func:`~dxq_lightning.calibration.report_frames.report_drawings`).
        methods: what each round ran (``"dxq"`` or ``"mi"``); default: ``summary.methods``, else the
            model in every round.
        agreements: per-frame edge agreement
            (:func:`~dxq_lightning.calibration.report_frames.frame_edge_agreements`).

    Returns:
        The path of ``report.html``.
    """
    out = Path(out_dir)
    figures = out / FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    rounds = summary.rounds
    methods = list(methods or summary.methods) or ["dxq"] * len(rounds)
    method = methods[-1]
    last = _rows_of_round(rows, len(rounds))
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>dxq calibrate report</title>"
        f"<style>{STYLE}</style></head><body>",
        "<h1>LiDAR-camera calibration report</h1>",
        verdict_banner(summary.quality),
        f"<p class='note'><code>{html.escape(summary.command)}</code></p>",
    ]
    frames = (
        f"{summary.frames_used} used of {summary.frames_total} "
        f"({summary.frames_skipped} skipped, {summary.frames_rejected} rejected as outliers)"
    )
    size_name = "network image size (H x W)" if "dxq" in methods else "image size (H x W)"
    info = [["method", _methods_text(methods)], ["checkpoint", summary.checkpoint], ["data", summary.data],
            [size_name, f"{summary.image_size[0]} x {summary.image_size[1]}"], ["frames", frames],
            ["rounds", len(rounds)]]  # fmt: skip
    parts.append(_table(["", "value"], info))
    parts += _result_section(summary)
    if drawings:
        parts.append("<h2>Before / after</h2>")
        parts.append(FRAMES_NOTE.format(model=MODEL_NOTE if any(d.network is not None for d in drawings) else ""))
        for k, drawing in enumerate(drawings):
            parts += _frame_section(figures, k, drawing)
    parts += _per_frame_section(figures, summary, last, method, agreements)
    parts.append(f"<h2>Frames (round {len(rounds)})</h2>")
    parts += _frames_table(last, method, summary.has_truth, agreements)
    parts.append("</body></html>")
    path = out / "report.html"
    path.write_text("\n".join(p for p in parts if p))
    return path


__all__ = ["FIGURES", "write_png", "write_report"]
