"""Does the model's correction depend on the camera image? The image-swap check of ``dxq calibrate``.

A model that matches the LiDAR scan to the camera image corrects the extrinsic only with the right
image. Shown the image of another frame, it should move somewhere else. A model that has learnt
a prior instead (for example the extrinsic of its training rig, read against the LiDAR's own scan
pattern in the depth image) gives about the same correction with any image. The first CPU-scale
model of this project did exactly that (docs/experiments.md). Such a model can agree with itself on every frame and still be wrong, and the per-frame
quality numbers cannot tell. This check can.

For up to ``max_frames`` frames that gave an estimate, frame ``i`` is run again with the image of
frame ``i + n // 2`` (its depth image, K and starting extrinsic unchanged). We compare
the median change between the two estimates with the median correction itself, separately for the
rotation and the translation. If the change is below ``RATIO_THRESHOLD`` times the correction, the
correction does not depend on the image and the check fails. The check needs frames of different
scenes (a drive): where all images are nearly the same (a static rig), it gives no verdict.
``dxq calibrate`` runs it on the model's first pass, both sides
(:func:`~dxq_lightning.calibration.rounds.run_image_check`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from dxq_lightning.geometry import calibration_error

#: A change below this fraction of the correction means the correction ignores the image.
RATIO_THRESHOLD = 0.5
#: Swapped images closer than this (median mean absolute difference, images in [0, 1]) are the
#: same scene (a static rig): a model that matches would give the same answer, so no verdict.
MIN_IMAGE_DIFFERENCE = 0.02
#: Corrections smaller than this (median over frames) are too small to test.
MIN_ROTATION_DEG = 0.1
MIN_TRANSLATION_CM = 0.5


@dataclass
class ImageCheck:
    """Outcome of :func:`image_swap_check`.

    Attributes:
        frames: number of frames compared.
        rotation_correction_deg / translation_correction_cm: median size of the correction
            (start to estimate with the frame's own image).
        rotation_change_deg / translation_change_cm: median difference between the estimates
            with the own image and with another frame's image.
        passed: True (the correction depends on the image), False (it does not), None (not
            testable: fewer than 2 frames, or a correction too small to test).
        message: one sentence for people.
    """

    frames: int
    rotation_correction_deg: float
    translation_correction_cm: float
    rotation_change_deg: float
    translation_change_cm: float
    passed: bool | None
    message: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _median_difference(T_a: list[np.ndarray], T_b: list[np.ndarray]) -> tuple[float, float]:
    """Median rotation (degrees) and translation (cm) of ``inv(T_a) T_b`` over the pairs."""
    e = calibration_error(torch.as_tensor(np.stack(T_a)), torch.as_tensor(np.stack(T_b)))
    return float(e["geodesic_deg"].median()), float(e["E_t"].median())


def compare_estimates(
    T_start: list[np.ndarray], T_own: list[np.ndarray], T_swapped: list[np.ndarray]
) -> ImageCheck:
    """The check's verdict from per-frame ``(4, 4)`` extrinsics: start, own image, swapped image."""
    n = len(T_own)
    if n < 2:
        return ImageCheck(n, 0.0, 0.0, 0.0, 0.0, None, "image check skipped: it needs at least 2 frames")
    rot_fix, trans_fix = _median_difference(T_start, T_own)
    rot_change, trans_change = _median_difference(T_own, T_swapped)
    testable = []
    if rot_fix >= MIN_ROTATION_DEG:
        testable.append(("rotation", rot_change, rot_fix, "deg"))
    if trans_fix >= MIN_TRANSLATION_CM:
        testable.append(("translation", trans_change, trans_fix, "cm"))
    if not testable:
        return ImageCheck(
            n, rot_fix, trans_fix, rot_change, trans_change, None,
            f"image check not testable: the model barely moved the extrinsic ({rot_fix:.3f} deg, "
            f"{trans_fix:.2f} cm median over {n} frames)",
        )  # fmt: skip
    blind = [t for t in testable if t[1] < RATIO_THRESHOLD * t[2]]
    detail = "; ".join(
        f"the {name} correction of {fix:.2f} {unit} changes by {change:.2f} {unit} ({change / fix:.0%})"
        for name, change, fix, unit in testable
    )
    if blind:
        message = (
            f"the correction hardly depends on the camera image. Shown another frame's image, {detail} "
            f"(median over {n} frames). The model has probably learnt a prior (such as its training rig's extrinsic), not matching the "
            "scan to this image: do not trust this extrinsic (docs/calibrate.md, 'Reading the quality numbers')"
        )
        return ImageCheck(n, rot_fix, trans_fix, rot_change, trans_change, False, message)
    message = f"the correction depends on the camera image: shown another frame's image, {detail} (median over {n} frames)"
    return ImageCheck(n, rot_fix, trans_fix, rot_change, trans_change, True, message)


def another_frame_shift(num_samples: int) -> int:
    """Sample ``i`` is shown the image of sample ``i + shift``: half the set away.

    Sets may list every frame ``repeat`` times in a row (``<id>#<k>``), so the neighbour
    (``shift`` 1) would mostly be the same frame's own image under another perturbation.
    """
    return num_samples // 2


def swapped_samples(samples: list[dict[str, Any]], shift: int | None = None) -> list[dict[str, Any]]:
    """Sample ``i`` with the image of sample ``i + shift`` (modulo the list; default:
    :func:`another_frame_shift`); all images have the network size."""
    n = len(samples)
    shift = another_frame_shift(n) if shift is None else shift
    return [dict(s, image=samples[(i + shift) % n]["image"]) for i, s in enumerate(samples)]


def image_swap_check(
    calibrator, samples: list[dict[str, Any]], T_own: list[np.ndarray], batch_size: int
) -> ImageCheck:
    """Run ``samples`` again with swapped images and compare with their own-image estimates ``T_own``.

    Args:
        calibrator: the :class:`~dxq_lightning.model.DXQCalibrator` (eval mode).
        samples: network samples of the frames (from ``prepare_sample``), starting extrinsic in ``T_init``.
        T_own: ``(4, 4)`` estimate of every sample with its own image.
        batch_size: frames per forward pass.
    """
    from dxq_lightning.calibration.estimate import run_batch

    if len(samples) < 2:
        return compare_estimates([], T_own, T_own)
    swapped = swapped_samples(samples)
    difference = float(
        np.median([(a["image"] - b["image"]).abs().mean().item() for a, b in zip(samples, swapped)])
    )
    if difference < MIN_IMAGE_DIFFERENCE:
        return ImageCheck(
            len(samples), 0.0, 0.0, 0.0, 0.0, None,
            f"image check not testable: the frames' images are nearly the same (median mean absolute "
            f"difference {difference:.3f}; a static scene?), so another frame's image is no control",
        )  # fmt: skip
    T_swapped: list[np.ndarray] = []
    for start in range(0, len(swapped), batch_size):
        out = run_batch(calibrator, swapped[start : start + batch_size])
        T_swapped += list(out.T_pred.detach().double().cpu().numpy())
    T_start = [s["T_init"].double().cpu().numpy() for s in samples]
    return compare_estimates(T_start, T_own, T_swapped)


__all__ = ["ImageCheck", "another_frame_shift", "compare_estimates", "image_swap_check", "swapped_samples"]
