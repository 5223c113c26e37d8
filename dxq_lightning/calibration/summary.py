"""What a calibration run found, typed: :class:`CalibrationSummary` and its rounds and poses.

:func:`build_summary` makes it from the rounds; ``extrinsic.yaml`` and the printed lines
(:mod:`~dxq_lightning.calibration.outputs`) and the report (:mod:`~dxq_lightning.calibration.report`)
read it. Code written against the plain mapping it replaces may still read it by key
(``summary["final_errors"]``, ``summary.get("quality")``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dxq_lightning.calibration.extrinsic_io import correction_fields, rotation_fields, translation_and_rpy
from dxq_lightning.calibration.outputs import mean_errors

__all__ = ["CalibrationSummary", "PoseSummary", "RoundSummary", "build_summary", "round_summary"]


class ReadByKey:
    """``obj[name]`` and ``obj.get(name, default)`` read the attribute ``name``."""

    def __getitem__(self, key: str) -> Any:
        try:
            return getattr(self, key)
        except AttributeError:
            raise KeyError(key) from None

    def get(self, key: str, default: Any = None) -> Any:
        return getattr(self, key, default)


@dataclass
class PoseSummary(ReadByKey):
    """One extrinsic ``T`` ``(4, 4)`` with its translation (m) and rotation (quaternion, rotation vector, rpy deg)."""

    T: np.ndarray
    translation_m: list[float]
    rotation_quaternion_wxyz: list[float]
    rotation_vector_deg: list[float]
    rotation_rpy_deg: list[float]

    @classmethod
    def of(cls, T: np.ndarray) -> PoseSummary:
        t, rpy = translation_and_rpy(T)
        return cls(T, t, **rotation_fields(T), rotation_rpy_deg=rpy)

    def fields(self) -> dict[str, list[float]]:
        """The numbers without ``T``, in the order ``extrinsic.yaml`` writes them."""
        return {
            "translation_m": self.translation_m,
            "rotation_quaternion_wxyz": self.rotation_quaternion_wxyz,
            "rotation_vector_deg": self.rotation_vector_deg,
            "rotation_rpy_deg": self.rotation_rpy_deg,
        }


@dataclass
class RoundSummary(ReadByKey):
    """One round: how many frames took part, its aggregate and its correction of the initial extrinsic.

    Attributes:
        round: 1, 2, ...
        frames_used: frames whose estimates entered the aggregate.
        inliers: of those, the frames the aggregate kept (refused ones not counted).
        refused: estimates beyond ``--max_correction``.
        threshold_cm: the aggregate's rejection threshold (``inf`` for a direct round).
        pose: the round's aggregate.
        correction_from_initial: :func:`~dxq_lightning.calibration.extrinsic_io.correction_fields`
            from the first frame's start to ``pose``.
        errors: mean errors against the ground truth (``{}`` without one).
        skipped: frames that could not be used.
    """

    round: int
    frames_used: int
    inliers: int
    refused: int
    threshold_cm: float
    pose: PoseSummary
    correction_from_initial: dict[str, Any]
    errors: dict[str, float]
    skipped: int

    @property
    def T(self) -> np.ndarray:
        """``(4, 4)`` the round's aggregate."""
        return self.pose.T

    def yaml_fields(self) -> dict[str, Any]:
        """The round as ``extrinsic.yaml``'s ``rounds`` list holds it."""
        return {
            "round": self.round,
            "frames_used": self.frames_used,
            "inliers": self.inliers,
            "refused": self.refused,
            "threshold_cm": self.threshold_cm,
            **self.pose.fields(),
            "correction_from_initial": self.correction_from_initial,
            "errors": self.errors,
            "skipped": self.skipped,
            "T_cam_lidar": self.T.tolist(),
        }


@dataclass
class CalibrationSummary(ReadByKey):
    """What ``extrinsic.yaml``, the report and the printed lines say of a run.

    Attributes:
        command: how the run was started.
        checkpoint: the checkpoint's path, or ``"none (--method mi)"``.
        data_path, kind, camera: the data folder, its layout and the camera used.
        image_size: ``[H, W]`` the network's input size (the frames' size for the direct method).
        methods: what each round ran (``"dxq"`` or ``"mi"``).
        frames_total: frames selected; frames_used: inliers of the last round;
        frames_skipped: unusable or failed in the last round; frames_rejected: outliers of the last
            round; frames_refused: last-round estimates beyond ``--max_correction``.
        rounds: one :class:`RoundSummary` per round.
        initial, final: the start of the first frame and the result.
        correction: ``inv(initial) @ final`` (:func:`~dxq_lightning.calibration.extrinsic_io.correction_fields`).
        has_truth: whether a ground truth was known; then initial_errors / final_errors (cm, deg).
        image_check: the image-swap check as a dict (:class:`~dxq_lightning.calibration.ImageCheck`), or None.
        quality: ``{"verdict", "reasons", "uncertainty_95"}``, or None before it is assessed.
        quality_evidence: what the verdict was judged on (with its settings), or None.
        direct_lines: the direct fit's per-axis confidence lines (a direct last round only).
        paths: the files written.
        phase_seconds: wall seconds per phase of the run (model, data, rounds, image check, start
            check, outputs, report), in the order they ran.
    """

    command: str
    checkpoint: str
    data_path: str
    kind: str
    camera: str
    image_size: list[int]
    methods: list[str]
    frames_total: int
    frames_used: int
    frames_skipped: int
    frames_rejected: int
    frames_refused: int
    rounds: list[RoundSummary]
    initial: PoseSummary
    final: PoseSummary
    correction: dict[str, Any]
    has_truth: bool = False
    initial_errors: dict[str, float] | None = None
    final_errors: dict[str, float] | None = None
    image_check: dict[str, Any] | None = None
    quality: dict[str, Any] | None = None
    quality_evidence: dict[str, Any] | None = None
    direct_lines: list[str] = field(default_factory=list)
    paths: list[Path] = field(default_factory=list)
    phase_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def data(self) -> str:
        """The data as a person reads it: ``"<path> (<kind>, camera <camera>)"``."""
        return f"{self.data_path} ({self.kind}, camera {self.camera})"

    @property
    def failed(self) -> bool:
        """Whether the result failed its quality check (then it is not a calibration)."""
        return (self.quality or {}).get("verdict") == "failed"


def round_summary(
    number: int, outcome, first_starts: dict[int, np.ndarray], truth: dict[int, np.ndarray]
) -> RoundSummary:
    """One round of the summary from its :class:`~dxq_lightning.calibration.rounds.RoundOutcome`."""
    mean = outcome.mean
    return RoundSummary(
        round=number,
        frames_used=len(outcome.used),
        inliers=len(outcome.usable()),
        refused=len(outcome.refused),
        threshold_cm=outcome.result.threshold * 100,
        pose=PoseSummary.of(mean),
        correction_from_initial=correction_fields(next(iter(first_starts.values()), mean), mean),
        errors=mean_errors(mean, truth) if truth else {},
        skipped=sum(e.skipped is not None for e in outcome.estimates),
    )


def build_summary(
    command: str,
    checkpoint: str,
    data: str,
    kind: str,
    camera: str,
    image_size: tuple[int, int],
    methods: list[str],
    n_frames: int,
    rows: list[dict[str, Any]],
    rounds: list[RoundSummary],
    truth: dict[int, np.ndarray],
    first_starts: dict[int, np.ndarray],
) -> CalibrationSummary:
    """The summary of the rounds (the checks' and the verdict's fields are set after)."""
    last = [row for row in rows if row["round"] == len(rounds)]
    mean = rounds[-1].T
    T_initial = next(iter(first_starts.values())) if first_starts else mean
    return CalibrationSummary(
        command=command,
        checkpoint=checkpoint,
        data_path=str(data),
        kind=kind,
        camera=camera,
        image_size=list(image_size),
        methods=list(methods),
        frames_total=n_frames,
        frames_used=rounds[-1].inliers,
        frames_skipped=sum(row["status"] in ("skipped", "failed") for row in last),
        frames_rejected=sum(row["status"] == "rejected" for row in last),
        frames_refused=rounds[-1].refused,
        rounds=rounds,
        initial=PoseSummary.of(T_initial),
        final=PoseSummary.of(mean),
        correction=correction_fields(T_initial, mean),
        has_truth=bool(truth),
        initial_errors=mean_errors(first_starts, truth) if truth else None,
        final_errors=mean_errors(mean, truth) if truth else None,
    )
