"""The gradient-orientation term against closed forms and a synthetic scene with a known optimum.

A linear intensity has an exact least-squares gradient; Sobel of a linear ramp is its slope;
the alignment of two gradient sets at a known angle is ``|cos|`` of it; and on a synthetic
scene whose LiDAR intensity is the albedo the camera sees, the term is lowest at the
generator's extrinsic.
"""

import math

import numpy as np
import pytest

from dxq_lightning.calibration.direct import JointObjective, prepare_view
from dxq_lightning.calibration.direct.edges import scanner_neighbours
from dxq_lightning.calibration.direct.gradients import (
    image_gradients,
    lidar_intensity_gradients,
    orientation_alignment,
)
from dxq_lightning.calibration.direct.views import GRADIENT_NEIGHBOURS
from dxq_lightning.data.synthetic import SyntheticScenes

# LiDAR x forward, y left, z up -> camera x right, y down, z forward
T_CAM_LIDAR = np.array([[0.0, -1, 0, 0.05], [0, 0, -1, -0.1], [1, 0, 0, -0.3], [0, 0, 0, 1]])
K = np.array([[500.0, 0, 320], [0, 500, 120], [0, 0, 1]])


def scan(ranges):
    """A 64-ring-like grid of points at ``ranges(az) (N,)`` metres: ``(N, 3)`` and its azimuths."""
    az = np.deg2rad(np.tile(np.linspace(-20, 20, 201), 12))
    el = np.deg2rad(np.repeat(np.linspace(-6, 2, 12), 201))
    r = ranges(az)
    return np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]), az


def pixels(points):
    cam = points @ T_CAM_LIDAR[:3, :3].T + T_CAM_LIDAR[:3, 3]
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def test_gradient_of_an_intensity_linear_in_the_pixels_is_exact():
    points, _ = scan(lambda az: np.full_like(az, 12.0))
    uv = pixels(points)
    a, b = 0.003, -0.002
    intensity = a * uv[:, 0] + b * uv[:, 1]
    g = lidar_intensity_gradients(points, intensity, T_CAM_LIDAR, K, scanner_neighbours(points, GRADIENT_NEIGHBOURS, elevation_weight=1.0))
    fitted = np.linalg.norm(g, axis=1) > 0
    assert fitted.mean() > 0.95
    # one ring alone (the neighbours on a line) cannot fix the gradient across it: left out
    on_ring = lidar_intensity_gradients(points, intensity, T_CAM_LIDAR, K, scanner_neighbours(points, 6))
    assert not np.linalg.norm(on_ring, axis=1).any()
    np.testing.assert_allclose(g[fitted], np.broadcast_to([a, b], g[fitted].shape), atol=1e-9)


def test_neighbours_across_a_depth_gap_do_not_make_an_intensity_edge():
    points, az = scan(lambda az: np.where(az < 0, 8.0, 16.0))  # a wall at 8 m, another at 16 m
    uv = pixels(points)
    a = 0.004
    intensity = a * uv[:, 0] + np.where(az < 0, 0.0, 0.5)  # the far wall is brighter
    g = lidar_intensity_gradients(points, intensity, T_CAM_LIDAR, K, scanner_neighbours(points, GRADIENT_NEIGHBOURS, elevation_weight=1.0))
    fitted = np.linalg.norm(g, axis=1) > 0
    step = np.abs(az) < np.deg2rad(0.5)  # the columns next to the gap
    assert fitted[step].mean() > 0.8
    np.testing.assert_allclose(g[fitted], np.broadcast_to([a, 0.0], g[fitted].shape), atol=1e-9)


def test_sobel_gradients_of_a_linear_ramp_are_its_slope():
    yy, xx = np.mgrid[:40, :60].astype(np.float32)
    gx, gy = image_gradients(0.01 * xx - 0.02 * yy, blur=1.0)
    np.testing.assert_allclose(gx[8:-8, 8:-8], 0.01, atol=1e-6)
    np.testing.assert_allclose(gy[8:-8, 8:-8], -0.02, atol=1e-6)


def test_alignment_is_the_weighted_absolute_cosine():
    rng = np.random.default_rng(0)
    angle = rng.uniform(0, 2 * np.pi, 5000)
    mags = rng.uniform(0.5, 2, 5000)
    g = mags[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    dot, mag = orientation_alignment(g, -3 * g)  # parallel, opposite sign: polarity does not matter
    assert dot / mag == pytest.approx(1.0)
    turn = np.deg2rad(60)
    rotated = g @ np.array([[np.cos(turn), np.sin(turn)], [-np.sin(turn), np.cos(turn)]])
    dot, mag = orientation_alignment(g, rotated)
    assert dot / mag == pytest.approx(0.5)  # |cos 60 deg|
    other = rng.uniform(0, 2 * np.pi, 5000)
    dot, mag = orientation_alignment(g, np.column_stack([np.cos(other), np.sin(other)]))
    assert dot / mag == pytest.approx(2 / math.pi, abs=0.02)  # unrelated orientations


def test_gradient_term_is_lowest_at_the_true_extrinsic_of_a_synthetic_scene():
    source = SyntheticScenes(2, seed=5, image_size=(188, 621), scan="fov")
    views = [prepare_view(f, f.T_cam_lidar, 2) for f in (source[0], source[1])]
    term = JointObjective(views, level=0, info_weight=0.0, gradient_weight=1.0)
    at_truth = term(np.zeros(6))
    assert 1 - at_truth > 2 / math.pi  # better aligned than unrelated orientations
    for axis in range(3, 6):
        for deg in (-1.0, 1.0):
            p = np.zeros(6)
            p[axis] = np.deg2rad(deg)
            assert term(p) > at_truth, (axis, deg)
