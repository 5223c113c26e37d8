"""The rounds of one calibration and what they tell about its quality.

:class:`CalibrationRound` is one round over a set of frames: :class:`ModelRound` (DXQ-Net on every
frame, a robust mean of the per-frame estimates) or :class:`DirectFitRound` (the direct fit of all
frames jointly). :func:`run_rounds` runs a method's rounds in order, each from the last one's result;
a per-frame estimate further from its start than ``--max_correction`` is refused there (counted as
failed, kept out of the aggregate). :func:`run_image_check` runs the image-swap check on round 1,
:func:`start_check` runs the same rounds again from a second start, and :func:`quality_evidence` gathers what :func:`~dxq_lightning.calibration.quality.assess_quality`
judges.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from dxq_lightning.calibration.aggregate import RobustMean, quality_weights, robust_se3_mean
from dxq_lightning.calibration.direct.calibrate_round import DirectRound, direct_round
from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.estimate import FrameEstimate, StartFn, estimate_frames, prepare_sample
from dxq_lightning.calibration.image_check import ImageCheck, image_swap_check
from dxq_lightning.calibration.quality import (
    QualityEvidence,
    QualitySettings,
    axis_deviations,
    beyond,
    probe_parameters,
)
from dxq_lightning.data.errors import DataError
from dxq_lightning.geometry import inverse_transform, perturbation_from_parameters

logger = logging.getLogger(__name__)

START_CHECK_FRAMES = 8
"""The start check runs on at most this many frames, spread over the set (its cost is a second run on them)."""


@dataclass
class RoundOutcome:
    """One round: the per-frame estimates, their weights and aggregate, and the frames refused.

    Attributes:
        method: ``dxq`` or ``mi``.
        estimates: one per frame of the round, in order.
        weights: ``(len(estimates),)`` quality weights (0: not used).
        used: positions in ``estimates`` that took part in the aggregate.
        result: the robust aggregate (for ``mi``, the joint fit).
        direct: the direct round, or None for a DXQ-Net round.
        refused: ``{position: message}`` estimates whose correction exceeds ``--max_correction``.
    """

    method: str
    estimates: list[FrameEstimate]
    weights: np.ndarray
    used: list[int]
    result: RobustMean
    direct: DirectRound | None = None
    refused: dict[int, str] = field(default_factory=dict)

    @property
    def mean(self) -> np.ndarray:
        return self.result.mean.numpy()

    def final_transforms(self) -> dict[int, np.ndarray]:
        """``{frame index: (4, 4)}`` the round's result per frame (a direct round's ``T_start_i @ D``)."""
        if self.direct is not None:
            return {e.index: e.T_pred for e in self.estimates if e.T_pred is not None}
        return {e.index: self.mean for e in self.estimates}

    def usable(self) -> list[int]:
        """Positions of the frames the aggregate kept that were not refused."""
        return [k for j, k in enumerate(self.used) if bool(self.result.inliers[j]) and k not in self.refused]


def refuse_implausible(
    estimates: list[FrameEstimate], first_starts: dict[int, np.ndarray], settings: QualitySettings
) -> dict[int, str]:
    """``{position: message}`` of the estimates further from their frame's first start than the bound."""
    refused = {}
    for k, est in enumerate(estimates):
        start = first_starts.get(est.index, est.T_start)
        if est.T_pred is None or start is None:
            continue
        correction = axis_deviations(start, est.T_pred)
        if axes := beyond(correction, settings.bound):
            shown = ", ".join(f"{a} {correction[i]:+.1f}" for i, a in enumerate(("x_cm", "y_cm", "z_cm", "roll_deg",
                              "pitch_deg", "yaw_deg")) if a in axes)  # fmt: skip
            refused[k] = (
                f"{est.file}: correction {shown} exceeds --max_correction {settings.max_translation_m:g} m / "
                f"{settings.max_rotation_deg:g} deg; frame refused"
            )
    return refused


def aggregate_round(estimates: list[FrameEstimate], data: str, refused: dict[int, str] | None = None):
    """Quality weights and the robust mean of one round's estimates, refused frames left out.

    When every estimate is refused, they are aggregated all the same: that result is reported as
    rejected (the verdict fails), never as the calibration.

    Returns:
        ``(weights (len(estimates),), positions of the frames used, RobustMean)``.
    """
    refused = refused or {}
    predicted = [k for k, e in enumerate(estimates) if e.T_pred is not None]
    if not predicted:
        reasons = "; ".join(e.skipped or "" for e in estimates[:3])
        raise CalibrateError(f"--data {data}: no frame could be calibrated ({reasons})")
    predicted = [k for k in predicted if k not in refused] or predicted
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


@runtime_checkable
class CalibrationRound(Protocol):
    """One round of a calibration over a set of frames (what :func:`run_rounds` asks of a round).

    Attributes:
        name: ``dxq`` or ``mi`` (the round's column in ``frames.csv`` and the report).
    """

    name: str

    def run(
        self, args, source, indices: Sequence[int], start: StartFn, image_size: tuple[int, int],
        first_starts: dict[int, np.ndarray], settings: QualitySettings, label: str,
    ) -> RoundOutcome:  # fmt: skip
        """Calibrate the frames ``indices`` of ``source`` from ``start``.

        ``first_starts`` are the frames' round-1 starts (empty in round 1), against which a per-frame
        correction is bounded; ``label`` names the round in progress bars.
        """
        ...


@dataclass(frozen=True)
class ModelRound:
    """DXQ-Net on every frame, refused corrections left out, the robust mean of the rest."""

    calibrator: Any
    name: str = "dxq"

    def run(
        self, args, source, indices: Sequence[int], start: StartFn, image_size: tuple[int, int],
        first_starts: dict[int, np.ndarray], settings: QualitySettings, label: str,
    ) -> RoundOutcome:  # fmt: skip
        estimates = estimate_frames(
            self.calibrator, source, indices, start, image_size, batch_size=args.batch_size,
            min_points=args.min_points, max_points=args.max_points, progress=args.progress, description=label,
        )  # fmt: skip
        refused = refuse_implausible(estimates, first_starts, settings)
        weights, used, result = aggregate_round(estimates, args.data, refused)
        return RoundOutcome(self.name, estimates, weights, used, result, None, refused)


@dataclass(frozen=True)
class DirectFitRound:
    """The direct fit: one correction for all frames jointly (``calibration.direct``), no model."""

    name: str = "mi"

    def run(
        self, args, source, indices: Sequence[int], start: StartFn, image_size: tuple[int, int],
        first_starts: dict[int, np.ndarray], settings: QualitySettings, label: str,
    ) -> RoundOutcome:  # fmt: skip
        direct = direct_round(source, indices, start, args.estimate, args.min_points, args.data, progress=args.progress)
        return RoundOutcome(self.name, direct.estimates, direct.weights, direct.used, direct.mean, direct)


def run_rounds(
    args, rounds: Sequence[CalibrationRound], source, indices: Sequence[int], start: StartFn,
    image_size: tuple[int, int], settings: QualitySettings, description: str = "round",
) -> tuple[list[RoundOutcome], dict[int, np.ndarray]]:  # fmt: skip
    """Every round over ``indices``, in order; rounds after the first start from the aggregate.

    Returns:
        ``(one RoundOutcome per round, {frame index: its round-1 start})``.
    """
    outcomes: list[RoundOutcome] = []
    first_starts: dict[int, np.ndarray] = {}
    for r, calibration_round in enumerate(rounds, start=1):
        label = f"{description} {r}/{len(rounds)}"
        outcome = calibration_round.run(args, source, indices, start, image_size, first_starts, settings, label)
        if r == 1:
            first_starts = {e.index: e.T_start for e in outcome.estimates if e.T_start is not None}
        outcomes.append(outcome)
        start = lambda index, frame, T=outcome.mean: T  # every frame restarts from the aggregate
    return outcomes, first_starts


def start_check(
    args, rounds: Sequence[CalibrationRound], source, indices: Sequence[int], image_size: tuple[int, int],
    final: RoundOutcome, settings: QualitySettings, select: Callable[[int, int], list[int]],
    warn: Callable[[str], None],
) -> np.ndarray | None:  # fmt: skip
    """The rounds again on up to :data:`START_CHECK_FRAMES` frames, from the result moved by the probe.

    Returns:
        ``(6,)`` the check's result relative to the run's (cm, deg, :func:`axis_deviations`) at the
        first frame both have; None when the check could not run (warned).
    """
    subset = [indices[i] for i in select(len(indices), START_CHECK_FRAMES)]
    probe = perturbation_from_parameters(torch.tensor([probe_parameters(settings)], dtype=torch.float64))
    probe_inv = inverse_transform(probe)[0].numpy()
    finals = final.final_transforms()
    fallback = final.mean
    try:
        check, _ = run_rounds(
            args, rounds, source, subset,
            lambda index, frame: finals.get(index, fallback) @ probe_inv, image_size, settings, "start check",
        )  # fmt: skip
    except (CalibrateError, DataError) as err:
        warn(f"start check could not run: {err}")
        return None
    check_finals = check[-1].final_transforms()
    common = [i for i in subset if i in check_finals and i in finals] or list(check_finals)
    if not common:
        return None
    i0 = common[0]
    return axis_deviations(finals.get(i0, fallback), check_finals[i0])


def run_image_check(
    args, calibrator, source, start: StartFn, image_size: tuple[int, int], estimates: list[FrameEstimate],
    select: Callable[[int, int], list[int]],
) -> ImageCheck | None:  # fmt: skip
    """The image-swap check (``calibration.image_check``) on up to ``--image_check_frames`` frames of round 1.

    Both sides of the comparison are the model's first pass: the estimate it read from the frame's own
    image before its refinement passes (``FrameEstimate.T_first_pass``) against one pass with another
    frame's image. The first pass is where the image decides the correction (the later passes refine
    from it), and one pass instead of all of them makes the check a quarter of the cost.
    """
    if args.image_check_frames <= 0:
        return None
    done = [e for e in estimates if e.T_first_pass is not None]
    if len(done) > args.image_check_frames:
        done = [done[i] for i in select(len(done), args.image_check_frames)]
    samples, T_own = [], []
    for est in done:
        sample, _ = prepare_sample(source, est.index, start, image_size, args.min_points, args.max_points)
        if sample is not None:
            samples.append(sample)
            T_own.append(est.T_first_pass)
    one_pass = calibrator.with_settings(refinement_rounds=1)
    with torch.no_grad():
        return image_swap_check(one_pass, samples, T_own, args.batch_size)


def quality_evidence(
    method: str, outcomes: list[RoundOutcome], T_initial: np.ndarray, image_check: ImageCheck | None,
    image_check_run: bool, start_shift: np.ndarray | None,
) -> QualityEvidence:  # fmt: skip
    """What the rounds observed, for :func:`~dxq_lightning.calibration.quality.assess_quality`."""
    final = outcomes[-1]
    model = [o for o in outcomes if o.direct is None]
    direct = [o for o in outcomes if o.direct is not None]
    evidence = QualityEvidence(
        method=method, correction=axis_deviations(T_initial, final.mean), frames_read=0, inliers=0,
        start_shift=start_shift, image_check=None if image_check is None else image_check.passed,
        image_check_run=image_check_run and image_check is not None,
    )  # fmt: skip
    if model:
        last = model[-1]
        usable = last.usable()
        evidence.frames_read = sum(e.T_pred is not None for e in last.estimates)
        evidence.inliers = len(usable)
        if usable:
            evidence.frame_transforms = np.stack([last.estimates[k].T_pred for k in usable])
            evidence.frame_weights = last.weights[usable]
        estimated = [e.T_pred for k, e in enumerate(last.estimates) if e.T_pred is not None and k not in last.refused]
        if estimated:
            evidence.frame_deviations = axis_deviations(last.mean, np.stack(estimated))
        if direct:
            evidence.method_difference = axis_deviations(last.mean, final.mean)
    else:
        evidence.frames_read = evidence.inliers = len(final.used)
    if direct:
        confidence = direct[-1].direct.result.confidence
        evidence.direct_resolution = np.asarray(confidence.resolution, dtype=np.float64)
        evidence.direct_observable = np.asarray(confidence.observable, dtype=bool)
    return evidence


__all__ = [
    "START_CHECK_FRAMES",
    "CalibrationRound",
    "DirectFitRound",
    "ModelRound",
    "RoundOutcome",
    "aggregate_round",
    "quality_evidence",
    "refuse_implausible",
    "run_image_check",
    "run_rounds",
    "start_check",
]
