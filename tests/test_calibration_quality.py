"""The per-axis 95 % half-width and the verdict of ``dxq calibrate`` (``calibration.quality``).

The half-width is checked against closed forms (Student's interval for frames with Gaussian
scatter, its coverage over many draws); each verdict rule triggers on a constructed case and not
on a clean one.
"""

import math

import numpy as np
import pytest
import torch
from scipy.stats import t as student_t

from dxq_lightning.calibration.quality import (
    AXIS_KEYS,
    PROBE_FRACTION,
    QualityEvidence,
    QualitySettings,
    assess_quality,
    axis_deviations,
    check_settings,
    jackknife_half_width,
    probe_parameters,
    robust_spread,
)
from dxq_lightning.geometry import calibration_error, perturbation_from_parameters

T_RIG = np.array([[0, -1, 0, 0.02], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1.0]])


def moved(params) -> np.ndarray:
    """``T_RIG @ dT`` for ``dT`` from ``[tx, ty, tz (m), roll, pitch, yaw (deg)]``."""
    return T_RIG @ perturbation_from_parameters(torch.tensor([params], dtype=torch.float64))[0].numpy()


def translated_frames(rng, n, sigma_cm) -> np.ndarray:
    """``(n, 4, 4)``: the rig moved by Gaussian translations (per axis ``sigma_cm``) in its own frame."""
    return np.stack([moved([*(rng.normal(0, sigma_cm / 100, 3)), 0, 0, 0]) for _ in range(n)])


def clean(**changes) -> QualityEvidence:
    """A run with every piece of evidence and nothing wrong: 6 frames agreeing to 0.5 cm / 0.02 deg."""
    rng = np.random.default_rng(7)
    frames = np.stack([moved([*rng.normal(0, 0.005, 3), *rng.normal(0, 0.02, 3)]) for _ in range(6)])
    evidence = QualityEvidence(
        method="dxq", correction=np.array([3.0, -2.0, 1.0, 1.0, -0.5, 0.8]), frames_read=6, inliers=6,
        frame_transforms=frames, frame_weights=np.ones(6), frame_deviations=axis_deviations(T_RIG, frames),
        start_shift=np.array([0.2, -0.1, 0.1, 0.01, 0.01, -0.01]), image_check=True, image_check_run=True,
    )  # fmt: skip
    for key, value in changes.items():
        setattr(evidence, key, value)
    return evidence


def codes(quality) -> list[str]:
    return [r.code for r in quality.reasons]


def test_axis_deviations_are_the_signed_paper_errors():
    rng = np.random.default_rng(0)
    T_a = moved([0.03, -0.02, 0.05, 2.0, -1.0, 3.0])
    T_b = np.stack([moved([*rng.normal(0, 0.05, 3), *rng.normal(0, 3, 3)]) for _ in range(5)])
    d = axis_deviations(T_a, T_b)
    e = calibration_error(torch.as_tensor(np.repeat(T_a[None], 5, 0)), torch.as_tensor(T_b))
    expected = np.stack([e[k].numpy() for k in ("E_x", "E_y", "E_z", "E_roll", "E_pitch", "E_yaw")], 1)
    np.testing.assert_allclose(np.abs(d), expected, atol=1e-10)
    np.testing.assert_allclose(axis_deviations(T_RIG, moved([0.01, -0.02, 0.03, 0, 0, 0])), [1, -2, 3, 0, 0, 0], atol=1e-9)


def test_jackknife_of_a_plain_mean_is_students_interval():
    """Pure translations, no rejection: the leave-one-out half-width is exactly t * s / sqrt(n)."""
    rng = np.random.default_rng(1)
    frames = translated_frames(rng, 8, sigma_cm=2.0)
    half = jackknife_half_width(frames, k=100.0)
    dev = axis_deviations(T_RIG, frames)[:, :3]
    expected = student_t.ppf(0.975, 7) * dev.std(0, ddof=1) / math.sqrt(8)
    np.testing.assert_allclose(half[:3], expected, rtol=1e-6)
    np.testing.assert_allclose(half[3:], 0.0, atol=1e-9)


def test_jackknife_interval_covers_the_truth_95_percent_of_the_time():
    """Gaussian scatter of 2 cm: over 60 draws of 4 frames (180 axis-draws) the 95 % interval holds the truth."""
    rng = np.random.default_rng(2)
    hits, widths = [], []
    for _ in range(60):
        frames = translated_frames(rng, 4, sigma_cm=2.0)
        mean = frames[:, :3, 3].mean(0)
        T_mean = np.eye(4)
        T_mean[:3, :3], T_mean[:3, 3] = T_RIG[:3, :3], mean
        half = jackknife_half_width(frames, k=100.0)
        hits.append(np.abs(axis_deviations(T_mean, T_RIG)[:3]) <= half[:3])
        widths.append(half[:3])
    coverage = np.mean(hits)
    assert 0.90 <= coverage <= 0.995  # binomial sd over 180 axis-draws: 1.6 %
    # The mean half-width: t * sigma * E[s/sigma] / sqrt(n), E[s/sigma] = c4(4) = 0.9213.
    assert np.mean(widths) == pytest.approx(student_t.ppf(0.975, 3) * 2.0 * 0.9213 / math.sqrt(4), rel=0.1)


def test_robust_spread_is_the_standard_deviation_of_gaussian_frames():
    rng = np.random.default_rng(3)
    d = rng.normal(0, [1, 2, 3, 0.1, 0.2, 0.3], (4000, 6))
    np.testing.assert_allclose(robust_spread(d), [1, 2, 3, 0.1, 0.2, 0.3], rtol=0.05)


def test_a_clean_run_is_ok_and_its_half_width_combines_the_evidence():
    q = assess_quality(clean())
    assert q.verdict == "ok" and q.reasons == []
    expected = np.sqrt(q.components["frames"] ** 2 + q.components["starts"] ** 2)
    np.testing.assert_allclose(q.uncertainty_95, expected)
    np.testing.assert_allclose(q.components["starts"], np.abs(clean().start_shift) / PROBE_FRACTION)
    block = q.as_dict()
    assert set(block) == {"verdict", "reasons", "uncertainty_95"} and list(block["uncertainty_95"]) == list(AXIS_KEYS)


@pytest.mark.parametrize(
    "changes, code, verdict",
    [
        ({"correction": np.array([16.0, 0, 0, 0, 0, 0])}, "correction_beyond_bound", "failed"),
        ({"correction": np.array([0, 0, 0, 0, 0, -8.0])}, "correction_beyond_bound", "failed"),
        ({"image_check": False}, "image_check_failed", "failed"),
        ({"frames_read": 13}, "most_frames_unusable", "failed"),
        ({"start_shift": np.array([0, 8.0, 0, 0, 0, 0])}, "uncertainty_beyond_bound", "failed"),
        ({"inliers": 1, "frame_transforms": None, "frame_deviations": None, "frames_read": 1}, "single_frame", "uncertain"),
        ({"inliers": 2, "frames_read": 2}, "few_frames", "uncertain"),
        ({"method": "dxq+mi", "method_difference": np.array([0, 0, 0, 0, 1.5, 0])}, "methods_disagree", "uncertain"),
        ({"image_check_run": False, "image_check": None}, "image_check_not_run", "uncertain"),
        ({"image_check": None}, "image_check_untestable", "uncertain"),
        ({"start_shift": None}, "start_check_not_run", "uncertain"),
        ({"start_shift": np.array([0, 0, 0, 0.6, 0, 0])}, "above_accuracy", "uncertain"),
    ],
)
def test_each_rule_triggers_on_its_case(changes, code, verdict):
    assert code not in codes(assess_quality(clean()))
    q = assess_quality(clean(**changes))
    assert code in codes(q) and q.verdict == verdict


def test_frames_that_scatter_beyond_the_start_range_fail():
    rng = np.random.default_rng(4)
    wild = np.stack([moved([*rng.normal(0, 0.3, 3), 0, 0, 0]) for _ in range(10)])
    q = assess_quality(clean(frame_deviations=axis_deviations(T_RIG, wild)))
    assert "frames_disagree" in codes(q) and q.verdict == "failed"


def test_too_little_evidence_widens_to_the_start_range():
    settings = QualitySettings(max_translation_m=0.1, max_rotation_deg=4.0)
    q = assess_quality(clean(inliers=1, frames_read=1, frame_transforms=None, frame_deviations=None), settings)
    np.testing.assert_allclose(q.uncertainty_95, [10, 10, 10, 4, 4, 4])
    assert q.widened.all() and q.verdict == "uncertain"
    # the direct method held x: only that axis is widened
    direct = clean(method="mi", frame_transforms=None, frame_deviations=None, image_check_run=False, image_check=None,
                   direct_resolution=np.array([np.nan, 0.2, 0.2, 0.01, 0.01, 0.01]),
                   direct_observable=np.array([False, True, True, True, True, True]))  # fmt: skip
    q = assess_quality(direct, settings)
    assert q.widened.tolist() == [True] + [False] * 5 and q.uncertainty_95[0] == 10 + 3.0  # the range + the correction
    # the start check's shift on a held axis is the probe itself: no failure from it
    probed = clean(**{**vars(direct), "start_shift": np.array([8.0, 0, 0, 0, 0, 0])})
    assert "uncertainty_beyond_bound" not in codes(assess_quality(probed, settings))
    probed.direct_observable = np.ones(6, dtype=bool)  # had x been estimated, 2 * 8 cm would fail it
    assert "uncertainty_beyond_bound" in codes(assess_quality(probed, settings))
    assert "axis_not_estimated" in codes(q) and "image_check_not_run" not in codes(q)  # mi has no model to check
    np.testing.assert_allclose(q.components["curvature"][1:], 1.959963984540054 * np.array([0.2, 0.2, 0.01, 0.01, 0.01]))
    # the direct method's z is biased beyond its curvature: 5 cm more where it estimated z, none where held
    np.testing.assert_allclose(q.components["bias"], [0, 0, 5.0, 0, 0, 0])
    others_z = np.sqrt(sum(c[2] ** 2 for name, c in q.components.items() if name != "bias"))
    assert 0 < others_z < 1 and q.uncertainty_95[2] == pytest.approx(math.hypot(others_z, 5.0), rel=1e-9)
    # x unknown to 13 cm looks, at 10 m, like 0.745 deg of rotation: added to every rotation axis
    coupling = math.degrees(0.13 / 10.0)
    assert q.components["coupling"][3:] == pytest.approx([coupling] * 3)
    rest = np.sqrt(sum(c[3:] ** 2 for name, c in q.components.items() if name != "coupling"))
    np.testing.assert_allclose(q.uncertainty_95[3:], np.hypot(rest, coupling))


def test_the_probe_is_half_the_bound_with_mixed_signs():
    p = probe_parameters(QualitySettings(max_translation_m=0.2, max_rotation_deg=6.0))
    assert p == [0.1, -0.1, 0.1, 3.0, -3.0, 3.0]


@pytest.mark.parametrize(
    "max_correction, accuracy, match",
    [
        ((0.0, 7.5), (5, 1), "--max_correction"),
        ((float("nan"), 7.5), (5, 1), "--max_correction"),
        ((15, 7.5), (5, 1), "metres, not centimetres"),
        ((0.15, 7.5), (-5, 1), "--accuracy"),
    ],
)
def test_bad_settings_name_the_option(max_correction, accuracy, match):
    with pytest.raises(ValueError, match=match):
        check_settings(max_correction, accuracy, 3)
    assert check_settings((0.15, 7.5), (5, 1), 3) == QualitySettings()
