"""How far to trust a calibration: a per-axis 95 % half-width and a verdict ``ok`` / ``uncertain`` / ``failed``.

The half-width is built from evidence that can reveal a failure, never from the local curvature
alone. Each piece is a 95 % half-width per axis of the paper's errors (x, y, z in cm; roll, pitch,
yaw in degrees, the axes of :func:`~dxq_lightning.geometry.calibration_error`):

- **frames**: agreement across frames, the leave-one-out (jackknife) spread of the robust aggregate
  (:func:`~dxq_lightning.calibration.robust_se3_mean`) times Student's t with ``n - 1`` degrees of
  freedom (:func:`jackknife_half_width`);
- **starts**: the whole method run again from a second start, the result moved by half the declared
  start range (:data:`PROBE_FRACTION`). A method that finds the extrinsic returns to the same place;
  one that only partly corrects, or lands in the nearest local minimum, moves by ``shift``. A start
  anywhere in the declared range can then move the result by up to ``shift / PROBE_FRACTION``;
- **methods**: ``|dxq - mi|`` where both ran (``dxq+mi``): one of two answers that far apart is
  off by at least half of it, and we do not know which;
- **curvature**: the direct method's resolution (:mod:`~dxq_lightning.calibration.direct.curvature`)
  times 1.96, a floor only: it is local and cannot see a wrong basin;
- **bias**: the direct method's systematic error on the axes where neither the curvature nor a
  second start can see it (:data:`DIRECT_BIAS_95`, measured on development cases).

They add as independent errors: root sum of squares. The result is then widened to the declared
start range (``--max_correction``) on every axis where the evidence is missing: one frame, fewer
than ``min_frames`` frames, a failed image-swap check. On an axis the direct method held or could not
observe the result is the start moved by the correction there, unchecked: its half-width is the start
range plus that correction. A translation left unestimated also biases the rotation fitted with it (it
absorbs the offset, seen at the scene's distance :data:`LEVER_ARM_M`): ``coupling`` adds that angle to
every rotation axis. Without evidence the start range is all we know.

The verdict's rules are listed in :func:`assess_quality`; every reason has a short code (for tools
gating on ``extrinsic.yaml``) and a sentence for people. Pure functions on arrays, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.stats import t as student_t

from dxq_lightning.calibration.aggregate import MAD_TO_SIGMA, robust_se3_mean
from dxq_lightning.calibration.direct.arbiter import TRANSLATION_MARGIN_M
from dxq_lightning.geometry import inverse_transform, matrix_to_euler

AXIS_KEYS = ("x_cm", "y_cm", "z_cm", "roll_deg", "pitch_deg", "yaw_deg")
"""Keys of ``uncertainty_95`` in ``extrinsic.yaml``, the paper's error axes."""
VERDICTS = ("ok", "uncertain", "failed")
PROBE_FRACTION = 0.5
"""The start check's second start is the result moved by this fraction of ``--max_correction``
on every axis (inside the training range of +-10 cm / +-5 deg for the default bound)."""
PROBE_SIGNS = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0])
"""Signs of the probe's axes (x, y, z, roll, pitch, yaw): not all alike, so couplings show."""
Z95 = 1.959963984540054
DIRECT_BIAS_95 = np.array([0.0, 0.0, 100 * TRANSLATION_MARGIN_M, 0.0, 0.0, 0.0])
"""The direct method's systematic error per axis (cm, deg), a 95 % half-width added where it estimates
the axis. Its height ``z`` comes from the scan's depth edges, whose fit is repeatable (a second start
returns to it, so the start check cannot see the error) but off by 1-7 cm: on the development cases
(``experiments/uncertainty_coverage.py --seed 3``, the 23 where ``mi`` estimated ``z``) the curvature's
half-width held the truth in 48 % of them, median 1.4 cm, against errors of median 1.8 cm and 90th
percentile 5.0 cm, the figure the direct method's start-range rule also allows
(:data:`~dxq_lightning.calibration.direct.arbiter.TRANSLATION_MARGIN_M`). The other axes were covered there (88-100 %) without it. On held-out cases (``--seed 4``)
z is covered in 98 % with it."""
LEVER_ARM_M = 10.0
"""Typical distance of the scene (the robust aggregate's lever arm): a translation error ``d`` not
estimated looks, at this distance, like a rotation of ``d / LEVER_ARM_M`` radians, which a rotation
fit absorbs."""


@dataclass(frozen=True)
class QualitySettings:
    """What the user declares: the start range (``--max_correction``) and the accuracy needed.

    Attributes:
        max_translation_m / max_rotation_deg: how far the start may be off, per axis.
        accuracy_cm / accuracy_deg: the accuracy the result is needed to (``--accuracy``): root sum
            of squares of the translation (rotation) half-widths above it makes the result ``uncertain``.
        min_frames: fewer usable frames than this make the result ``uncertain``.
    """

    max_translation_m: float = 0.15
    max_rotation_deg: float = 7.5
    accuracy_cm: float = 5.0
    accuracy_deg: float = 1.0
    min_frames: int = 3

    @property
    def bound(self) -> np.ndarray:
        """``(6,)`` the start range per axis in cm and degrees."""
        return np.array([self.max_translation_m * 100] * 3 + [self.max_rotation_deg] * 3)

    @property
    def accuracy(self) -> np.ndarray:
        """``(6,)`` the needed accuracy per axis in cm and degrees."""
        return np.array([self.accuracy_cm] * 3 + [self.accuracy_deg] * 3)


@dataclass
class QualityEvidence:
    """What a run observed, every pose as a signed deviation ``(6,)`` in cm / deg (:func:`axis_deviations`).

    Attributes:
        method: ``dxq``, ``mi`` or ``dxq+mi``.
        correction: ``(6,)`` the final result relative to the initial start.
        frames_read: frames that reached the estimator (not skipped as unreadable or out of view).
        inliers: frames the final aggregate used.
        frame_transforms / frame_weights: ``(M, 4, 4)`` / ``(M,)`` the per-frame estimates and quality
            weights of the last round that had per-frame estimates (DXQ-Net); None for the direct method.
        frame_deviations: ``(M', 6)`` every estimated frame (not refused) from the result; None as above.
        start_shift: ``(6,)`` the start check's result from the result; None: not run.
        method_difference: ``(6,)`` the direct round's result from the model's; None unless ``dxq+mi``.
        image_check: True / False / None (not testable) when run; ``image_check_run`` False when not.
        direct_resolution: ``(6,)`` the direct fit's resolution (NaN: held, inf: flat); None without one.
        direct_observable: ``(6,)`` bool; None without a direct fit.
    """

    method: str
    correction: np.ndarray
    frames_read: int
    inliers: int
    frame_transforms: np.ndarray | None = None
    frame_weights: np.ndarray | None = None
    frame_deviations: np.ndarray | None = None
    start_shift: np.ndarray | None = None
    method_difference: np.ndarray | None = None
    image_check: bool | None = None
    image_check_run: bool = False
    direct_resolution: np.ndarray | None = None
    direct_observable: np.ndarray | None = None


@dataclass
class Reason:
    """One reason for a verdict: ``code`` for tools, ``message`` for people, and the verdict it forces."""

    code: str
    message: str
    verdict: str

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


@dataclass
class Quality:
    """The outcome of :func:`assess_quality`.

    Attributes:
        verdict: ``ok``, ``uncertain`` or ``failed``.
        reasons: why it is not ``ok`` (empty when it is).
        uncertainty_95: ``(6,)`` the 95 % half-width per axis (cm, deg), after widening.
        components: ``{name: (6,)}`` the evidence's half-widths before combining.
        widened: ``(6,)`` bool, the axes widened to the start range for missing evidence.
    """

    verdict: str
    reasons: list[Reason]
    uncertainty_95: np.ndarray
    components: dict[str, np.ndarray] = field(default_factory=dict)
    widened: np.ndarray = field(default_factory=lambda: np.zeros(6, dtype=bool))

    def as_dict(self) -> dict[str, Any]:
        """The ``quality`` block of ``extrinsic.yaml`` and of the summary (plain Python)."""
        return {
            "verdict": self.verdict,
            "reasons": [r.as_dict() for r in self.reasons],
            "uncertainty_95": {k: round(float(v), 4) for k, v in zip(AXIS_KEYS, self.uncertainty_95)},
        }

    def evidence_dict(self) -> dict[str, Any]:
        """The half-width of every piece of evidence and the widened axes (``extrinsic.yaml``'s ``quality_evidence``)."""
        return {
            "components_95": {
                name: {k: round(float(v), 4) for k, v in zip(AXIS_KEYS, values)} for name, values in self.components.items()
            },
            "widened_to_start_range": [k for k, w in zip(AXIS_KEYS, self.widened) if w],
        }


def axis_deviations(T_ref: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Signed per-axis deviation of ``T`` from ``T_ref``: ``inv(T_ref) @ T`` as x, y, z (cm), roll, pitch, yaw (deg).

    The signed form of :func:`~dxq_lightning.geometry.calibration_error`: with ``T_ref`` an estimate
    and ``T`` the truth, the absolute values are that function's ``E_x ... E_yaw``.

    Args:
        T_ref: ``(4, 4)``.
        T: ``(4, 4)`` or ``(M, 4, 4)``.

    Returns:
        ``(6,)`` or ``(M, 6)``.
    """
    T = np.asarray(T, dtype=np.float64)
    single = T.ndim == 2
    stack = torch.as_tensor(T[None] if single else T)
    ref = torch.as_tensor(np.asarray(T_ref, dtype=np.float64)).expand_as(stack)
    d = inverse_transform(ref) @ stack
    out = torch.cat([d[:, :3, 3] * 100.0, torch.rad2deg(matrix_to_euler(d[:, :3, :3]))], dim=-1).numpy()
    return out[0] if single else out


def jackknife_half_width(transforms: np.ndarray, weights: np.ndarray | None = None, **robust: Any) -> np.ndarray:
    """95 % half-width per axis of the robust aggregate from leave-one-out re-aggregations.

    ``se^2 = (n - 1) / n * sum_j |theta_(j) - mean_j theta_(j)|^2`` per axis, where ``theta_(j)`` is
    :func:`~dxq_lightning.calibration.robust_se3_mean` without frame ``j`` (a deviation from the
    full aggregate, :func:`axis_deviations`); half-width ``t_{0.975, n-1} * se``. For a plain mean
    this is exactly Student's interval ``t * s / sqrt(n)``.

    Args:
        transforms: ``(n, 4, 4)`` the frames the aggregate used, ``n >= 2``.
        weights: ``(n,)`` their weights (default: equal).
        **robust: passed to :func:`robust_se3_mean` (``k``, ``lever_arm`` ...).

    Returns:
        ``(6,)`` cm and degrees.
    """
    T = np.asarray(transforms, dtype=np.float64)
    n = T.shape[0]
    if n < 2:
        raise ValueError(f"the jackknife needs at least 2 frames, got {n}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    full = robust_se3_mean(torch.as_tensor(T), torch.as_tensor(w), **robust).mean.numpy()
    leave_one_out = []
    for j in range(n):
        keep = np.arange(n) != j
        w_keep = w[keep] if w[keep].sum() > 0 else np.ones(n - 1)
        mean = robust_se3_mean(torch.as_tensor(T[keep]), torch.as_tensor(w_keep), **robust).mean.numpy()
        leave_one_out.append(axis_deviations(full, mean))
    theta = np.stack(leave_one_out)
    se = np.sqrt((n - 1) / n * ((theta - theta.mean(0)) ** 2).sum(0))
    return float(student_t.ppf(0.975, n - 1)) * se


def robust_spread(deviations: np.ndarray) -> np.ndarray:
    """Per-axis robust standard deviation ``1.4826 * MAD`` of ``(M, 6)`` deviations; ``(6,)``."""
    d = np.asarray(deviations, dtype=np.float64)
    return MAD_TO_SIGMA * np.median(np.abs(d - np.median(d, axis=0)), axis=0)


def probe_parameters(settings: QualitySettings) -> list[float]:
    """The start check's offset ``[tx, ty, tz (m), roll, pitch, yaw (deg)]``: :data:`PROBE_FRACTION` of the bound."""
    bound = np.array([settings.max_translation_m] * 3 + [settings.max_rotation_deg] * 3)
    return [float(v) for v in PROBE_FRACTION * PROBE_SIGNS * bound]


def beyond(values: np.ndarray, limit: np.ndarray) -> list[str]:
    """The axis keys where ``|values| > limit`` (both ``(6,)``)."""
    return [k for k, v, m in zip(AXIS_KEYS, np.abs(values), limit) if v > m]


def _axes_text(values: np.ndarray, keys: list[str] | None = None) -> str:
    keys = keys or list(AXIS_KEYS)
    return ", ".join(f"{k[:-3] if k.endswith('_cm') else k[:-4]} {values[AXIS_KEYS.index(k)]:+.2f} {k.split('_')[-1]}" for k in keys)


def uncertainty_components(evidence: QualityEvidence, min_frames: int = 3) -> dict[str, np.ndarray]:
    """The 95 % half-widths ``(6,)`` of each piece of evidence the run has (module docstring).

    The frames' jackknife needs ``max(2, min_frames)`` frames: below that Student's t (12.7 for two
    frames) makes it meaningless, and the half-width is widened to the start range instead.
    """
    parts: dict[str, np.ndarray] = {}
    if evidence.frame_transforms is not None and len(evidence.frame_transforms) >= max(2, min_frames):
        parts["frames"] = jackknife_half_width(evidence.frame_transforms, evidence.frame_weights)
    if evidence.start_shift is not None:
        parts["starts"] = np.abs(evidence.start_shift) / PROBE_FRACTION
    if evidence.method_difference is not None:
        parts["methods"] = np.abs(evidence.method_difference)
    if evidence.direct_resolution is not None:
        r = np.asarray(evidence.direct_resolution, dtype=np.float64)
        parts["curvature"] = np.where(np.isfinite(r), Z95 * np.nan_to_num(r, nan=0.0, posinf=0.0), 0.0)
        parts["bias"] = np.where(np.isfinite(r), DIRECT_BIAS_95, 0.0)
    return parts


def assess_quality(evidence: QualityEvidence, settings: QualitySettings | None = None) -> Quality:
    """The per-axis 95 % half-width and the verdict of one run.

    ``failed`` (exit code 3; the result is not written as a calibration) when
      - ``correction_beyond_bound``: the result is further from the start than ``--max_correction``;
      - ``image_check_failed``: the model's correction does not depend on the camera image;
      - ``most_frames_unusable``: fewer than half the frames read gave a usable estimate;
      - ``frames_disagree``: the frames' robust spread exceeds the start range on an axis;
      - ``uncertainty_beyond_bound``: the evidence's half-width exceeds the start range on an axis
        (the result is no better known than the start);
    ``uncertain`` when
      - ``single_frame`` / ``few_frames``: fewer than ``min_frames`` frames used;
      - ``methods_disagree``: ``dxq`` and ``mi`` differ by more than the accuracy on an axis;
      - ``axis_not_estimated``: the direct method held or could not observe an axis;
      - ``image_check_not_run`` / ``image_check_untestable``: nothing tested whether the model reads the image;
      - ``start_check_not_run``: nothing tested whether the result depends on the start;
      - ``above_accuracy``: the root sum of squares of the translation (rotation) half-widths exceeds
        ``accuracy_cm`` (``accuracy_deg``), so ``E_t`` / ``E_r`` may exceed them;
    ``ok`` otherwise.

    Args:
        evidence: what the run observed.
        settings: the declared start range and the accuracy needed (default: :class:`QualitySettings`).

    Returns:
        :class:`Quality`.
    """
    s = settings or QualitySettings()
    bound, accuracy = s.bound, s.accuracy
    reasons: list[Reason] = []
    components = uncertainty_components(evidence, s.min_frames)
    evidence_95 = np.sqrt(sum((c**2 for c in components.values()), np.zeros(6)))
    widened = np.zeros(6, dtype=bool)
    # Axes the direct method held or could not see: the result there is the start moved by the
    # correction, with no evidence at all (the start check's shift there is the probe itself).
    unseen = np.zeros(6, dtype=bool)
    if evidence.direct_observable is not None:
        unseen = ~np.asarray(evidence.direct_observable, dtype=bool)

    if axes := beyond(evidence.correction, bound):
        reasons.append(Reason("correction_beyond_bound", f"the correction from the start ({_axes_text(evidence.correction, axes)}) "
                              f"exceeds --max_correction {s.max_translation_m:g} m / {s.max_rotation_deg:g} deg", "failed"))  # fmt: skip
    is_model = evidence.method != "mi"
    if is_model and evidence.image_check is False:
        widened[:] = True
        reasons.append(Reason("image_check_failed", "the model's correction hardly changes when it is shown another "
                              "frame's image: it does not come from this rig's images", "failed"))  # fmt: skip
    if evidence.inliers * 2 < evidence.frames_read:
        reasons.append(Reason("most_frames_unusable", f"only {evidence.inliers} of {evidence.frames_read} frames gave a "
                              "usable estimate (the others were refused, rejected or failed)", "failed"))  # fmt: skip
    if evidence.frame_deviations is not None and len(evidence.frame_deviations) >= 2:
        spread = robust_spread(evidence.frame_deviations)
        if axes := beyond(spread, bound):
            reasons.append(Reason("frames_disagree", f"the frames scatter more than the start range ({_axes_text(spread, axes)}, "
                                  "robust standard deviation)", "failed"))  # fmt: skip
    if axes := beyond(np.where(unseen, 0.0, evidence_95), bound):
        reasons.append(Reason("uncertainty_beyond_bound", f"the evidence allows errors beyond the start range "
                              f"({_axes_text(evidence_95, axes)} at 95 %)", "failed"))  # fmt: skip

    if evidence.inliers < s.min_frames:
        widened[:] = True
        code = "single_frame" if evidence.inliers <= 1 else "few_frames"
        reasons.append(Reason(code, f"{evidence.inliers} frame(s) used (fewer than {s.min_frames}): too little evidence "
                              "to tell a good result from a bad one; the uncertainty is the start range", "uncertain"))  # fmt: skip
    if evidence.method_difference is not None and (axes := beyond(evidence.method_difference, accuracy)):
        reasons.append(Reason("methods_disagree", "the model and the direct refinement disagree by more than the accuracy "
                              f"needed ({_axes_text(evidence.method_difference, axes)})", "uncertain"))  # fmt: skip
    if unseen.any():
        widened |= unseen
        names = ", ".join(k for k, u in zip(AXIS_KEYS, unseen) if u)
        reasons.append(Reason("axis_not_estimated", f"the direct method held or could not observe {names}: "
                              "their uncertainty is the start range plus the correction there", "uncertain"))  # fmt: skip
    if is_model and not evidence.image_check_run:
        reasons.append(Reason("image_check_not_run", "the image-swap check was off, so nothing tested that the model "
                              "reads this rig's images", "uncertain"))  # fmt: skip
    elif is_model and evidence.image_check is None:
        reasons.append(Reason("image_check_untestable", "the image-swap check could not decide (too few frames, "
                              "nearly identical images or a tiny correction)", "uncertain"))  # fmt: skip
    if evidence.start_shift is None:
        reasons.append(Reason("start_check_not_run", "the start check was off, so nothing tested that the result "
                              "does not depend on the start", "uncertain"))  # fmt: skip

    half_width = np.where(widened, np.maximum(evidence_95, bound), evidence_95)
    half_width = np.where(unseen, bound + np.abs(evidence.correction), half_width)
    if unseen[:3].any():  # the rotation absorbs the translation it could not fit (docs/calibrate.md)
        coupling = math.degrees(float(np.linalg.norm(half_width[:3][unseen[:3]])) / 100 / LEVER_ARM_M)
        components["coupling"] = np.array([0, 0, 0, coupling, coupling, coupling], dtype=np.float64)
        half_width[3:] = np.where(unseen[3:], half_width[3:], np.hypot(half_width[3:], coupling))
    t_norm, r_norm = float(np.linalg.norm(half_width[:3])), float(np.linalg.norm(half_width[3:]))
    if t_norm > s.accuracy_cm or r_norm > s.accuracy_deg:
        reasons.append(Reason("above_accuracy", f"the 95 % half-widths combine to {t_norm:.2f} cm and {r_norm:.2f} deg, "
                              f"above the accuracy needed ({s.accuracy_cm:g} cm, {s.accuracy_deg:g} deg)", "uncertain"))  # fmt: skip
    verdict = max((r.verdict for r in reasons), key=VERDICTS.index, default="ok")
    return Quality(verdict, reasons, half_width, components, widened)


def check_settings(max_correction, accuracy, min_frames: int) -> QualitySettings:
    """:class:`QualitySettings` from the options ``(metres, degrees)``, ``(cm, degrees)`` and a count.

    Raises:
        ValueError: naming the option, for a value that is not a positive finite number in range.
    """
    if len(max_correction) != 2 or not all(math.isfinite(v) and v > 0 for v in max_correction):
        raise ValueError(f"--max_correction {' '.join(map(str, max_correction))}: expected two positive numbers, "
                         "metres and degrees (e.g. --max_correction 0.15 7.5)")  # fmt: skip
    if max_correction[0] > 5 or max_correction[1] > 90:
        raise ValueError(f"--max_correction {max_correction[0]:g} {max_correction[1]:g}: at most 5 m and 90 deg "
                         "(metres, not centimetres; e.g. --max_correction 0.15 7.5)")  # fmt: skip
    if len(accuracy) != 2 or not all(math.isfinite(v) and v > 0 for v in accuracy):
        raise ValueError(f"--accuracy {' '.join(map(str, accuracy))}: expected two positive numbers, "
                         "centimetres and degrees (e.g. --accuracy 5 1)")  # fmt: skip
    if min_frames < 1:
        raise ValueError(f"--min_frames {min_frames}: must be >= 1")
    return QualitySettings(float(max_correction[0]), float(max_correction[1]), float(accuracy[0]), float(accuracy[1]), int(min_frames))


__all__ = [
    "AXIS_KEYS",
    "PROBE_FRACTION",
    "Quality",
    "QualityEvidence",
    "QualitySettings",
    "Reason",
    "assess_quality",
    "axis_deviations",
    "beyond",
    "check_settings",
    "jackknife_half_width",
    "probe_parameters",
    "robust_spread",
    "uncertainty_components",
]
