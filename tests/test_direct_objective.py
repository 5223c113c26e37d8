"""The direct method's building blocks against independent references.

Soft histogram vs a per-sample loop, information measures vs closed forms, bilinear
sampling vs OpenCV's remap, the correction vs the project's Euler convention, the
finite-difference Hessian vs a known quadratic, and the depth-edge detector on a scan
with a known step.
"""

import math

import cv2
import numpy as np
import pytest
import torch

from dxq_lightning.calibration.direct import (
    correction_matrix,
    mutual_information,
    normalized_information_distance,
    soft_joint_histogram,
)
from dxq_lightning.calibration.direct.curvature import finite_difference_hessian
from dxq_lightning.calibration.direct.edges import depth_edge_points, edge_score_map
from dxq_lightning.calibration.direct.objective import sample_bilinear
from dxq_lightning.calibration.direct.views import visible_from_camera
from dxq_lightning.geometry import perturbation_from_parameters


def test_soft_histogram_matches_a_per_sample_loop():
    rng = np.random.default_rng(0)
    a, b, w = rng.uniform(0, 1, 200), rng.uniform(0, 1, 200), rng.uniform(0.5, 2, 200)
    bins = 8
    expected = np.zeros((bins, bins))
    for x, y, wt in zip(a, b, w):  # each sample split over its 4 neighbouring bin centres
        px, py = x * (bins - 1), y * (bins - 1)
        i, j = min(int(px), bins - 2), min(int(py), bins - 2)
        fx, fy = px - i, py - j
        expected[i, j] += wt * (1 - fx) * (1 - fy)
        expected[i, j + 1] += wt * (1 - fx) * fy
        expected[i + 1, j] += wt * fx * (1 - fy)
        expected[i + 1, j + 1] += wt * fx * fy
    got = soft_joint_histogram(a, b, bins, weights=w, smoothing=0)
    np.testing.assert_allclose(got, expected, atol=1e-12)
    smoothed = soft_joint_histogram(a, b, bins, weights=w, smoothing=1.0)
    assert smoothed.sum() == pytest.approx(w.sum())  # smoothing keeps the mass


def test_soft_histogram_of_no_samples_is_an_empty_float_histogram():
    # an extrinsic that puts every point out of view leaves no samples; the blur must not fail on it
    empty = soft_joint_histogram(np.zeros(0), np.zeros(0), 8, smoothing=1.0)
    assert empty.shape == (8, 8) and empty.dtype == np.float64 and not empty.any()


def test_information_measures_closed_forms():
    k = 4
    identity = np.eye(k)  # B is a function of A, both uniform: I = log k, H(A, B) = log k
    assert mutual_information(identity) == pytest.approx(math.log(k))
    assert normalized_information_distance(identity) == pytest.approx(0.0, abs=1e-12)
    independent = np.outer([0.1, 0.2, 0.3, 0.4], [0.25, 0.25, 0.5, 0.0])
    assert mutual_information(independent) == pytest.approx(0.0, abs=1e-12)
    assert normalized_information_distance(independent) == pytest.approx(1.0)
    p = np.array([[0.3, 0.1], [0.1, 0.5]])
    expected = sum(
        p[i, j] * math.log(p[i, j] / (p[i].sum() * p[:, j].sum())) for i in range(2) for j in range(2)
    )
    assert mutual_information(p * 7) == pytest.approx(expected)  # scale-free


def test_bilinear_sampling_matches_opencv_remap():
    rng = np.random.default_rng(1)
    image = rng.uniform(0, 1, (30, 40)).astype(np.float32)
    uv = np.column_stack([rng.uniform(-2, 41, 500), rng.uniform(-2, 31, 500)])
    values, inside = sample_bilinear(image, uv)
    ref = cv2.remap(image, uv[:, :1].astype(np.float32), uv[:, 1:].astype(np.float32), cv2.INTER_LINEAR)[:, 0]
    assert inside.sum() > 300 and (~inside).sum() > 20
    np.testing.assert_allclose(values, ref[inside], atol=2e-3)  # OpenCV uses 5-bit fixed-point weights
    u, v = uv[:, 0], uv[:, 1]
    np.testing.assert_array_equal(inside, (u >= 0) & (u < 39) & (v >= 0) & (v < 29))


def test_correction_matrix_is_the_projects_euler_convention():
    p = np.array([0.1, -0.05, 0.2, 0.3, -0.2, 0.5])  # m, rad
    params = torch.tensor([[*p[:3], *np.rad2deg(p[3:])]], dtype=torch.float64)
    expected = perturbation_from_parameters(params)[0].numpy()
    np.testing.assert_allclose(correction_matrix(p), expected, atol=1e-12)


def test_finite_difference_hessian_of_a_quadratic():
    A = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, -0.5], [0.0, -0.5, 2.0]])
    x0 = np.array([0.2, -0.1, 0.3])
    f = lambda x: 0.5 * (x - x0) @ A @ (x - x0) + 7.0
    hessian = finite_difference_hessian(f, np.zeros(3), np.array([0.1, 0.2, 0.05]))
    np.testing.assert_allclose(hessian, A, atol=1e-9)


def test_depth_edges_are_the_near_side_of_a_range_step():
    az = np.deg2rad(np.linspace(-20, 20, 401))
    el = np.deg2rad(np.repeat([-2.0, -1.6, -1.2], 401))
    az = np.tile(az, 3)
    r = np.where(az < 0, 10.0, 20.0)  # a wall at 10 m on the right, 20 m on the left
    points = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    edge = depth_edge_points(points)
    expected = (az < 0) & (az > -np.deg2rad(0.15))  # the last near column before the jump (0.1 deg steps)
    np.testing.assert_array_equal(edge, expected)


def test_edge_score_map_is_exp_of_the_euclidean_distance_to_the_edges():
    grey = np.zeros((40, 60), np.float32)
    grey[:, 30:] = 1.0
    grey[25:, 10:20] = 0.6
    score = edge_score_map(grey, tau=3.0)
    edges = cv2.Canny((grey * 255).astype(np.uint8), 40, 120) > 0
    assert edges[:, 29:31].any(axis=1).all()  # the step is found on every row
    ey, ex = np.nonzero(edges)
    yy, xx = np.mgrid[:40, :60]
    # every pixel to every edge pixel
    brute = np.sqrt((yy[..., None] - ey) ** 2 + (xx[..., None] - ex) ** 2).min(-1)
    np.testing.assert_allclose(score, np.exp(-brute / 3.0), atol=1e-3)


def test_points_behind_a_nearer_point_of_their_cell_are_hidden():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-40, 200, (400, 2))
    z = rng.uniform(2, 40, 400)
    visible = visible_from_camera(uv, z, cell=8)
    cells = np.floor(uv / 8).astype(int)
    for i in range(len(z)):  # brute force: the nearest point of the same cell decides
        same = (cells == cells[i]).all(axis=1)
        assert visible[i] == (z[i] <= z[same].min() * 1.05 + 0.3)
    assert 0 < visible.sum() < len(z)
