"""What the report needs of the frames: the drawings of a few, the edge agreement of many.

Frames are read again from the source at full resolution (the calibration itself may have seen
them resized); every frame is drawn with the start it began from and the final extrinsic.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from dxq_lightning.calibration.edge_view import edge_agreement, image_edges, scan_depth_edges
from dxq_lightning.calibration.estimate import frame_views, prepare_sample
from dxq_lightning.calibration.frame_drawing import FrameDrawing, project_scan
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame

AGREEMENT_FRAMES = 20
"""Frames (spread evenly over those processed) of the per-frame edge-agreement chart."""


@dataclass
class NetworkViews:
    """How to get the model's uncertainty of a frame (``--method dxq`` / ``dxq+mi``)."""

    calibrator: Any
    image_size: tuple[int, int]
    min_points: int
    max_points: int | None

    def __call__(self, source: Sequence[Frame], index: int, T_start: np.ndarray, T_after, T_truth) -> dict | None:
        sample, _ = prepare_sample(
            source, index, lambda i, frame: T_start, self.image_size, self.min_points, self.max_points
        )
        return None if sample is None else frame_views(self.calibrator, sample, T_after, T_truth)


def _read(source: Sequence[Frame], index: int) -> Frame | None:
    try:
        return source[index]
    except (DataError, ValueError):  # already reported as skipped by the calibration
        return None


def _drawing(frame: Frame, title: str, T_start, T_after, T_truth=None, network=None) -> FrameDrawing:
    points = frame.points[:, :3].astype(np.float64)
    return FrameDrawing(title, frame.image, frame.K, points, T_start, np.asarray(T_after), T_truth, network)


def report_drawings(
    source: Sequence[Frame],
    picks: Sequence[dict[str, Any]],
    starts: dict[int, np.ndarray],
    T_after: np.ndarray,
    truth: dict[int, np.ndarray],
    network: NetworkViews | None = None,
    progress: bool = False,
) -> list[FrameDrawing]:
    """One :class:`FrameDrawing` per picked ``frames.csv`` row (``index``, ``frame_id``).

    Args:
        starts: frame index to the extrinsic it started from (``(4, 4)``).
        T_after: ``(4, 4)`` the final extrinsic.
        truth: frame index to its ground truth, where known.
        network: the model's uncertainty views, or None (a direct round has none).
    """
    drawings = []
    for row in tqdm(picks, desc="report: drawing frames", unit="frame", disable=not progress, leave=False):
        i = int(row["index"])
        frame = _read(source, i)
        if frame is None or i not in starts:
            continue
        T_start = starts[i]
        views = None if network is None else network(source, i, T_start, T_after, truth.get(i))
        drawings.append(_drawing(frame, str(row["frame_id"]), T_start, T_after, truth.get(i), views))
    return drawings


def frame_edge_agreements(
    source: Sequence[Frame],
    rows: Sequence[dict[str, Any]],
    starts: dict[int, np.ndarray],
    T_after: np.ndarray,
    count: int = AGREEMENT_FRAMES,
    progress: bool = False,
) -> list[tuple[str, float, float]]:
    """``(frame id, share at the start, share at the result)`` of up to ``count`` processed frames.

    The share: depth edges on image edges (:func:`~dxq_lightning.calibration.edge_view.edge_agreement`).
    """
    processed = [r for r in rows if r["status"] in ("inlier", "rejected") and int(r["index"]) in starts]
    if len(processed) > count:
        processed = [processed[k] for k in np.linspace(0, len(processed) - 1, count).round().astype(int)]
    out = []
    for row in tqdm(processed, desc="report: edge agreement", unit="frame", disable=not progress, leave=False):
        i = int(row["index"])
        frame = _read(source, i)
        if frame is None:
            continue
        drawing = _drawing(frame, str(row["frame_id"]), starts[i], T_after)
        edges, points = image_edges(frame.image), scan_depth_edges(drawing)
        shares = []
        for T in (drawing.T_before, drawing.T_after):
            p = project_scan(points, T, frame.K, frame.image_size)
            shares.append(edge_agreement(edges, p.uv[p.inside]))
        out.append((drawing.title, *shares))
    return out


__all__ = ["AGREEMENT_FRAMES", "NetworkViews", "frame_edge_agreements", "report_drawings"]
