"""The report's charts (Matplotlib, written as PNG): per-frame quality, error against quality, edge agreement.

- :func:`quality_chart` (the model's rounds): sigma, RMS, kept points, weight, distance from the aggregate;
- :func:`error_vs_quality_plot` (the model's rounds, with a ground truth): per-frame error against them;
- :func:`edge_agreement_chart` (every method, no ground truth needed): per frame, the share of the
  scan's depth edges on image edges at the start and at the result
  (:func:`~dxq_lightning.calibration.edge_view.edge_agreement`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    _pyplot().close(fig)
    return path


def quality_chart(rows: Sequence[dict[str, Any]], path: Path, threshold_cm: float | None) -> Path:
    """Per-frame quality of one round: sigma, RMS, kept points, weight, distance from the mean.

    Args:
        rows: the ``frames.csv`` rows of one round.
        path: the PNG to write.
        threshold_cm: the aggregate's rejection threshold (cm), drawn on the distance panel.
    """
    plt = _pyplot()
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
    return _save(fig, path)


def error_vs_quality_plot(rows: Sequence[dict[str, Any]], path: Path, final_errors: dict[str, float]) -> Path:
    """Per-frame errors against ground truth versus the model's uncertainty and the weight.

    Args:
        rows: the ``frames.csv`` rows of one round (with ``E_t``/``E_r`` columns).
        path: the PNG to write.
        final_errors: ``E_t`` (cm) and ``E_r`` (deg) of the aggregated extrinsic, drawn as lines.
    """
    plt = _pyplot()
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
    return _save(fig, path)


def edge_agreement_chart(agreements: Sequence[tuple[str, float, float]], path: Path) -> Path:
    """Per frame, the share of depth edges on image edges at the start and at the result.

    Args:
        agreements: ``(frame id, share at the start, share at the result)``, shares in ``[0, 1]``.
        path: the PNG to write.
    """
    plt = _pyplot()
    x = np.arange(len(agreements))
    before = 100 * np.array([a[1] for a in agreements], dtype=float)
    after = 100 * np.array([a[2] for a in agreements], dtype=float)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.35 * len(agreements) + 2), 3.6))
    ax.bar(x - 0.2, before, width=0.4, color="tab:grey", label="start")
    ax.bar(x + 0.2, after, width=0.4, color="tab:green", label="result")
    ax.set_ylabel("depth edges on\nimage edges (%)")
    ax.set_xticks(x)
    ax.set_xticklabels([str(a[0]).split("/")[-1] for a in agreements], rotation=90, fontsize=7)
    ax.legend(fontsize=8)
    ax.set_title("per-frame edge agreement (higher is better; a frame that falls is suspect)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


__all__ = ["edge_agreement_chart", "error_vs_quality_plot", "quality_chart"]
