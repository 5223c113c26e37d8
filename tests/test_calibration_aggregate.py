"""Robust quality-weighted SE(3) mean: closed forms, an independent log map, known outliers.

The independent reference for the tangent-space optimality condition is an SE(3) log built
from SciPy's rotation vector and the closed-form inverse of the left Jacobian
``V(omega)``, not the Kornia-based ``se3_log`` the aggregator uses.
"""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dxq_lightning.calibration import quality_weights, robust_se3_mean, robust_threshold
from dxq_lightning.geometry import perturbation_from_parameters


def transform(params):
    """``(6,)`` ``[tx, ty, tz (m), roll, pitch, yaw (deg)]`` -> ``(4, 4)`` float64."""
    return perturbation_from_parameters(torch.tensor([params], dtype=torch.float64))[0]


def scipy_se3_log(T: np.ndarray) -> np.ndarray:
    """``[rho, omega]`` with ``t = V(omega) rho``, ``V = I + (1 - cos a)/a^2 W + (a - sin a)/a^3 W^2``."""
    omega = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    a = np.linalg.norm(omega)
    W = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if a < 1e-9:
        V = np.eye(3) + 0.5 * W
    else:
        V = np.eye(3) + (1 - math.cos(a)) / a**2 * W + (a - math.sin(a)) / a**3 * W @ W
    return np.concatenate([np.linalg.solve(V, T[:3, 3]), omega])


def weighted_tangent_sum(mean: np.ndarray, transforms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(mean)
    return sum(w * scipy_se3_log(inv @ T) for T, w in zip(transforms, weights))


def noisy_around(T0, n, sigma_t, sigma_deg, rng):
    """``T0 @ dT_i`` with Gaussian translation (m) and Euler-angle (deg) noise."""
    noise = np.concatenate([rng.normal(0, sigma_t, (n, 3)), rng.normal(0, sigma_deg, (n, 3))], axis=1)
    return torch.stack([T0 @ transform(p.tolist()) for p in noise])


T0 = transform([0.27, -0.08, -0.06, 91.0, -1.5, 89.0])


def test_identical_inputs_give_that_input_whatever_the_weights():
    T = T0.expand(7, 4, 4).clone()
    w = torch.tensor([0.1, 5.0, 1.0, 2.0, 0.3, 9.0, 1.0], dtype=torch.float64)
    result = robust_se3_mean(T, w)
    torch.testing.assert_close(result.mean, T0, atol=1e-12, rtol=0)
    assert result.inliers.all()
    assert float(result.residuals.max()) < 1e-12
    assert result.converged


def test_common_rotation_gives_the_weighted_average_translation():
    # mean^-1 T_i = [[I, R0^T (t_i - t)], [0, 1]], so the fixed point is t = sum w_i t_i / sum w_i.
    rng = np.random.default_rng(0)
    t = rng.normal(0, 0.05, (9, 3))
    T = T0.expand(9, 4, 4).clone()
    T[:, :3, 3] = torch.from_numpy(t)
    w = rng.uniform(0.1, 3.0, 9)
    result = robust_se3_mean(T, torch.from_numpy(w), k=1e6)  # no rejection
    np.testing.assert_allclose(result.mean[:3, 3].numpy(), np.average(t, axis=0, weights=w), atol=1e-12)
    torch.testing.assert_close(result.mean[:3, :3], T0[:3, :3], atol=1e-12, rtol=0)
    # The weights matter: the unweighted mean is elsewhere.
    plain = robust_se3_mean(T, None, k=1e6).mean[:3, 3].numpy()
    np.testing.assert_allclose(plain, t.mean(axis=0), atol=1e-12)
    assert np.abs(plain - np.average(t, axis=0, weights=w)).max() > 1e-3


def test_rotations_about_one_axis_give_the_weighted_mean_angle():
    angles = np.array([2.0, -1.0, 0.5, 3.0, 1.5])  # degrees about the camera's z axis
    w = np.array([1.0, 4.0, 0.5, 2.0, 1.0])
    T = torch.stack([T0 @ transform([0, 0, 0, 0, 0, a]) for a in angles])
    result = robust_se3_mean(T, torch.from_numpy(w), k=1e6)
    expected = T0 @ transform([0, 0, 0, 0, 0, float(np.average(angles, weights=w))])
    torch.testing.assert_close(result.mean, expected, atol=1e-12, rtol=0)


def test_outlier_frames_are_rejected_and_the_rest_averaged_by_weight():
    rng = np.random.default_rng(1)
    good = noisy_around(T0, 20, 0.005, 0.05, rng)
    bad = torch.stack(
        [T0 @ transform(p) for p in ([0.2, 0, 0, 0, 0, 0], [0, 0, 0, 0, 4.0, 0], [-0.1, 0.1, 0, 2, -2, 1])]
    )
    T = torch.cat([good[:7], bad[:1], good[7:14], bad[1:], good[14:]])
    is_outlier = np.zeros(len(T), dtype=bool)
    is_outlier[[7, 15, 16]] = True
    w = rng.uniform(0.5, 2.0, len(T))
    w[15] = 50.0  # a confident outlier must still be rejected
    result = robust_se3_mean(T, torch.from_numpy(w))
    np.testing.assert_array_equal(result.inliers.numpy(), ~is_outlier)
    # The fixed point: the weighted tangent sum over the inliers vanishes (independent log map).
    residual = weighted_tangent_sum(result.mean.numpy(), T.numpy()[~is_outlier], w[~is_outlier])
    assert np.abs(residual).max() < 1e-9
    # Close to the truth, unlike the non-robust mean.
    naive = robust_se3_mean(T, torch.from_numpy(w), k=1e6).mean
    err = lambda M: float(torch.linalg.norm(torch.linalg.inv(T0) @ M - torch.eye(4, dtype=torch.float64)))
    assert err(result.mean) < 0.01 < err(naive)
    np.testing.assert_array_equal(result.weights.numpy() > 0, ~is_outlier)


def test_residuals_are_translation_and_angle_of_the_relative_transform():
    rng = np.random.default_rng(2)
    T = noisy_around(T0, 6, 0.02, 0.3, rng)
    result = robust_se3_mean(T, lever_arm=7.0)
    inv = np.linalg.inv(result.mean.numpy())
    rel = [inv @ Ti for Ti in T.numpy()]
    trans = np.array([np.linalg.norm(D[:3, 3]) for D in rel])
    angle = np.array([Rotation.from_matrix(D[:3, :3]).magnitude() for D in rel])
    np.testing.assert_allclose(result.translation_residuals.numpy(), trans, atol=1e-12)
    np.testing.assert_allclose(result.rotation_residuals.numpy(), angle, atol=1e-9)
    np.testing.assert_allclose(result.residuals.numpy(), np.sqrt(trans**2 + (7.0 * angle) ** 2), atol=1e-9)
    expected_tangent = np.stack([scipy_se3_log(D) for D in rel])
    np.testing.assert_allclose(result.tangent.numpy(), expected_tangent, atol=1e-9)


def test_zero_weight_frames_take_no_part():
    rng = np.random.default_rng(3)
    T = noisy_around(T0, 8, 0.01, 0.1, rng)
    wild = (T0 @ transform([1.0, 0, 0, 30, 0, 0]))[None]
    w = torch.ones(8, dtype=torch.float64)
    with_wild = robust_se3_mean(
        torch.cat([T, wild]), torch.cat([w, torch.zeros(1, dtype=torch.float64)]), k=1e6
    )
    without = robust_se3_mean(T, w, k=1e6)
    torch.testing.assert_close(with_wild.mean, without.mean, atol=1e-12, rtol=0)
    assert not bool(with_wild.inliers[-1]) and with_wild.inliers[:-1].all()
    assert float(with_wild.residuals[-1]) > 0.9  # still measured


def test_robust_threshold_hand_checked():
    r = torch.tensor([1.0, 2.0, 3.0, 4.0, 100.0], dtype=torch.float64)
    # median 3, |r - 3| = [2, 1, 0, 1, 97] -> MAD 1
    assert robust_threshold(r, k=3.0, min_threshold=0.0) == pytest.approx(3.0 + 3 * 1.4826)
    assert robust_threshold(torch.zeros(4, dtype=torch.float64), k=3.0, min_threshold=1e-3) == 1e-3


def test_at_least_half_the_frames_are_kept():
    rng = np.random.default_rng(4)
    params = rng.standard_cauchy((15, 6)) * np.array([0.02] * 3 + [0.5] * 3)
    T = torch.stack([T0 @ transform(p.tolist()) for p in params])
    result = robust_se3_mean(T)
    assert int(result.inliers.sum()) >= 8


def test_bad_arguments_raise():
    T = T0.expand(3, 4, 4).clone()
    with pytest.raises(ValueError, match="positive weight"):
        robust_se3_mean(T, torch.zeros(3))
    with pytest.raises(ValueError, match=">= 0"):
        robust_se3_mean(T, torch.tensor([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match=r"\(M, 4, 4\)"):
        robust_se3_mean(T[:, :3])
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        robust_se3_mean(T, torch.ones(2))


def test_quality_weights_hand_checked():
    sigma = torch.tensor([1.0, 2.0, 0.5, 1.0, float("nan")])
    rms = torch.tensor([1.0, 0.0, 0.5, 1.0, 1.0])
    kept = torch.tensor([100, 400, 50, 100, 100])
    ok = torch.tensor([True, True, True, False, True])
    w = quality_weights(sigma, rms, kept, ok)
    torch.testing.assert_close(w, torch.tensor([50.0, 100.0, 100.0, 0.0, 0.0], dtype=torch.float64))
