"""The direct method as one round of ``dxq calibrate``: method choice, the frame loop, extra outputs.

A direct round gives the same records as a DXQ-Net round (one
:class:`~dxq_lightning.calibration.estimate.FrameEstimate` per frame, a robust mean), so
``frames.csv``, ``extrinsic.yaml`` and the report are written by the same code. Frame ``i``'s
estimate is ``T_start_i @ D`` with the one correction ``D`` fitted to all frames jointly.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tqdm.auto import tqdm

from dxq_lightning.calibration.aggregate import RobustMean, frame_distances
from dxq_lightning.calibration.direct.curvature import AXES, UNITS
from dxq_lightning.calibration.direct.refine import DirectResult, refine_views
from dxq_lightning.calibration.direct.views import DirectInputError, prepare_view
from dxq_lightning.calibration.estimate import FrameEstimate, StartFn, _frame_id, frame_file
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame
from dxq_lightning.geometry import inverse_transform, project_points, se3_log

METHODS = ("dxq", "mi", "dxq+mi")


def resolve_method(method: str | None, ckpt: str | None) -> str:
    """``--method`` or its default (``dxq`` with ``--ckpt``, else ``mi``).

    Raises:
        ValueError: a method that runs DXQ-Net without ``--ckpt``.
    """
    chosen = method or ("dxq" if ckpt else "mi")
    if chosen != "mi" and not ckpt:
        raise ValueError(
            f"--method {chosen}: needs --ckpt (a trained DXQ-Net checkpoint); --method mi needs none"
        )
    return chosen


def frame_image_size(source: Sequence[Frame], indices: Sequence[int]) -> tuple[int, int]:
    """``(H, W)`` of the first readable frame (the direct method works at full resolution)."""
    size = getattr(source, "image_size", None)
    for index in indices if size is None else ():
        try:
            return source[index].image_size
        except (DataError, ValueError):
            continue
    return tuple(size) if size is not None else (0, 0)


@dataclass
class DirectRound:
    """One direct round: per-frame records, equal weights, their mean and the fit itself."""

    estimates: list[FrameEstimate]
    weights: np.ndarray
    used: list[int]
    mean: RobustMean
    result: DirectResult


def direct_round(
    source: Sequence[Frame],
    indices: Sequence[int],
    start: StartFn,
    estimate: str,
    min_points: int,
    data: str,
    progress: bool = False,
) -> DirectRound:
    """Prepare every frame (bad ones are skipped, ``skipped`` says why) and refine them jointly.

    ``progress``: tqdm bars (on stderr) for the frames and for the stages of the search, as the
    model's rounds have (:func:`~dxq_lightning.calibration.estimate.estimate_frames`).

    Raises:
        DataError: naming ``data``, when no frame can be used.
    """
    estimates, views, used = [], [], []
    frames_bar = tqdm(indices, desc="mi: preparing frames", unit="frame", disable=not progress, leave=False)
    for k, index in enumerate(frames_bar):
        est = FrameEstimate(index=index, frame_id=_frame_id(source, index), file=frame_file(source, index))
        estimates.append(est)
        try:
            frame = source[index]
        except (DataError, ValueError) as err:
            est.skipped = f"unreadable: {err}"
            continue
        est.T_source = frame.T_cam_lidar.copy()
        est.T_start = np.asarray(start(index, frame), dtype=np.float64)
        try:
            view = prepare_view(frame, est.T_start)
        except DirectInputError as err:
            est.skipped = f"{est.file}: {err}; frame skipped"
            continue
        if view.in_view < min_points:
            est.skipped = (
                f"{est.file}: only {view.in_view} LiDAR point(s) in view (need {min_points}); frame skipped"
            )
            continue
        est.kept_points = view.in_view
        views.append(view)
        used.append(k)
    if not views:
        reasons = "; ".join(e.skipped or "" for e in estimates[:3])
        raise DataError(data, f"no frame can be used by the direct method ({reasons})")
    with tqdm(desc="mi: search", unit="stage", disable=not progress, leave=False) as bar:

        def stage_done(done: int, total: int, step: str) -> None:
            bar.total = total
            bar.set_postfix_str(step, refresh=False)
            bar.update(done - bar.n)
            bar.refresh()  # also when a stage starts (done unchanged): show what runs now

        result = refine_views(views, estimate=estimate, progress=stage_done)
    for k in used:
        estimates[k].T_pred = estimates[k].T_start @ result.correction
        estimates[k].ok = True
    weights = np.zeros(len(estimates))
    weights[used] = 1.0 / len(used)
    mean = joint_mean(result.T, [estimates[k].T_pred for k in used])
    return DirectRound(estimates, weights, used, mean, result)


def joint_mean(T: np.ndarray, transforms: list[np.ndarray]) -> RobustMean:
    """The joint fit as the round's aggregate: every frame took part, none is rejected.

    The per-frame extrinsics ``T_start_i @ D`` differ only where the frames' starts differ;
    their distances from ``T`` (the first frame's) are still reported.
    """
    stack = torch.as_tensor(np.stack(transforms))
    mean = torch.as_tensor(T)
    d, dt, dr = frame_distances(mean, stack)
    m = len(transforms)
    return RobustMean(
        mean=mean, inliers=torch.ones(m, dtype=torch.bool), residuals=d, translation_residuals=dt,
        rotation_residuals=dr, tangent=se3_log(inverse_transform(mean.expand_as(stack)) @ stack),
        weights=torch.full((m,), 1.0 / m, dtype=torch.float64), threshold=float("inf"), iterations=0,
        converged=True,
    )  # fmt: skip


def direct_frame_views(
    sample: dict[str, Any], T_after: np.ndarray, T_truth: np.ndarray | None
) -> dict[str, np.ndarray]:
    """What the report draws for one frame of a direct round: the scan before, after[, truth].

    The same keys as :func:`~dxq_lightning.calibration.estimate.frame_views` less the network's
    uncertainty (a direct round has none), so the report draws the same before/after overlays.

    Args:
        sample: from :func:`~dxq_lightning.calibration.estimate.prepare_sample`, starting at
            the initial extrinsic (its ``T_init``).
        T_after: ``(4, 4)`` the calibrated extrinsic; T_truth: the ground truth, or None.

    Returns:
        ``image (H, W, 3) uint8``, ``uv_before``/``uv_after``[/``uv_truth``] ``(N, 2)``,
        ``inverse_depth (N,)`` and ``in_front (N,)`` bool under ``T_after``.
    """
    points = sample["points"].double()[None]
    K = sample["K"].double()[None]

    def project(T) -> np.ndarray:
        return project_points(points, torch.as_tensor(T, dtype=torch.float64)[None], K)[0][0].numpy()

    T_after = np.asarray(T_after, dtype=np.float64)
    z = (points[0].numpy() @ T_after[:3, :3].T + T_after[:3, 3])[:, 2]
    views = {
        "image": (sample["image"].permute(1, 2, 0).float().numpy() * 255).round().astype(np.uint8),
        "uv_before": project(sample["T_init"]),
        "uv_after": project(T_after),
        "inverse_depth": 1.0 / np.maximum(z, 0.1),
        "in_front": z > 0.1,
    }
    if T_truth is not None:
        views["uv_truth"] = project(T_truth)
    return views


BRANCH_TERMS = {"edges": "depth edges", "gradients": "gradient orientation"}
PARAMETER_NAMES = ("tx_m", "ty_m", "tz_m", "roll_deg", "pitch_deg", "yaw_deg")
AXES_NOTE = "the LiDAR's own axes: x forward, y left, z up on KITTI"


def direct_summary(result: DirectResult) -> dict[str, Any]:
    """What ``extrinsic.yaml`` records of the direct fit (plain Python)."""
    return {
        "measure": result.measure,
        "branch": result.branch,
        "estimate": result.estimate,
        "frames": result.frames,
        "points": result.points,
        "objective_start": result.objective_start,
        "objective_final": result.objective_final,
        "evaluations": result.evaluations,
        "correction_lidar_frame": dict(zip(PARAMETER_NAMES, map(float, result.parameters))),
        "confidence": result.confidence.as_dict(),
        "branches": branch_summary(result),
    }


def branch_summary(result: DirectResult) -> dict[str, Any]:
    """Every branch's result, the arbiter's score of it and whether it stayed within the start range."""
    a = result.arbitration
    summary: dict[str, Any] = {}
    for k, (name, q) in enumerate(result.branches.items()):
        summary[name] = {"correction_lidar_frame": dict(zip(PARAMETER_NAMES, map(float, q)))}
        if a is not None:
            summary[name] |= {"arbiter_score": a.scores[k], "within_start_range": a.in_range[k]}
    if a is not None:
        summary["chosen_because"] = a.reason
    if result.wide_search is not None:
        summary["wide_search"] = result.wide_search.as_dict()
    return summary


def _resolution(r: float, unit: str) -> str:
    if np.isnan(r):
        return "fixed"
    return f"+-{r:.2g} {unit}" if np.isfinite(r) else "flat"


def confidence_lines(result: DirectResult) -> list[str]:
    """Terminal lines: the per-axis resolution and the warnings."""
    cells = [f"{a} {_resolution(r, u)}" for a, u, r in zip(AXES, UNITS, result.confidence.resolution)]
    return [
        f"direct refinement resolution per axis ({AXES_NOTE}): " + ", ".join(cells),
        *[f"warning: {w}" for w in result.confidence.warnings],
    ]


def append_to_outputs(out: Path, result: DirectResult) -> None:
    """Add the fit to ``extrinsic.yaml`` (a ``direct_refinement`` block) and ``report.html`` (a section)."""
    yaml_path = out / "extrinsic.yaml"
    if yaml_path.is_file():
        with yaml_path.open("a") as f:
            f.write(yaml.safe_dump({"direct_refinement": direct_summary(result)}, sort_keys=False))
    report = out / "report.html"
    if not report.is_file():
        return
    c = result.confidence
    rows = "".join(
        f"<tr><td>{a}</td><td>{'' if np.isnan(cv) else f'{cv:.3g}'}</td><td>{_resolution(r, u)}</td>"
        f"<td>{'yes' if o else 'NO'}</td></tr>"
        for a, u, cv, r, o in zip(AXES, UNITS, c.curvature, c.resolution, c.observable)
    )
    section = (
        f"<h2>Direct refinement ({result.measure} + {BRANCH_TERMS.get(result.branch, result.branch)}, "
        f"{result.frames} frames)</h2>"
        f"<p class='note'>Objective {result.objective_start:.5f} at the start, {result.objective_final:.5f} "
        "at the result. Resolution: how far an axis alone must move to raise the objective by its noise "
        f"level ({AXES_NOTE}).</p><table><tr><th>axis</th><th>curvature (per cm^2 / deg^2)</th>"
        f"<th>resolution</th><th>observable</th></tr>{rows}</table>"
        + "".join(f"<p class='warn'>{html.escape(w)}</p>" for w in c.warnings)
    )
    text = report.read_text()
    text = text.replace("</body>", section + "</body>", 1) if "</body>" in text else text + section
    report.write_text(text)
