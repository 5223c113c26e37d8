"""Alignment scores: closed-form checks on hand-made frames, then the real frames.

On the real frames the true calibration is compared with itself rotated by +-2 degrees
about each camera axis. What is measured on the shared data (and asserted below):

- mutual information summed over each dataset's frames ranks the truth first against
  all six rotations on every dataset;
- the plain edge-distance score does so on the KITTI raw / odometry frames, the full
  object training scans and the stereo pair, but NOT on the vegetation-heavy KITTI-360
  frames (it prefers at least one rotated calibration there). It also misses one
  rotation on the two reduced training scans and on the single testing/000007 frame;
  that is only recorded here, not asserted (one or two frames are too few to call).
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest
import torch

from dxq_lightning.baselines.alignment import (
    axis_rotation,
    depth_discontinuities,
    edge_alignment_score,
    mutual_information,
    project_lidar,
    rotate_extrinsic,
    rotated_extrinsics,
)
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.kitti import KittiObject, KittiOdometry, KittiRaw
from dxq_lightning.data.kitti360 import Kitti360
from dxq_lightning.geometry import pixel_indices, project_points

ROTATIONS = ["+x", "-x", "+y", "-y", "+z", "-z"]


# ---------------------------------------------------------------- hand-made frames


def _frame(image: np.ndarray, cam_points: np.ndarray, intensity: np.ndarray, K: np.ndarray) -> Frame:
    """A frame whose LiDAR frame is the camera frame (``T_cam_lidar = I``)."""
    points = np.c_[cam_points, intensity].astype(np.float32)
    return Frame(image=image, points=points, K=K, T_cam_lidar=np.eye(4), frame_id="t", camera="c")


def _grid_frame(grey_of_intensity, h=30, w=40, seed=0):
    """One point per pixel centre, 10 m away; the image grey is a function of the intensity."""
    rng = np.random.default_rng(seed)
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    rows, cols = np.mgrid[0:h, 0:w]
    z = 10.0
    cam = np.c_[
        (cols.ravel() - K[0, 2]) * z / K[0, 0], (rows.ravel() - K[1, 2]) * z / K[1, 1], np.full(h * w, z)
    ]
    intensity = rng.integers(0, 8, size=h * w) / 8.0 + 1 / 16  # 8 levels in (0, 1)
    grey = grey_of_intensity(intensity, rng).reshape(h, w).astype(np.uint8)
    return _frame(np.repeat(grey[..., None], 3, axis=2), cam, intensity, K), intensity, grey


def _mi_reference(a: np.ndarray, b: np.ndarray, a_edges, b_edges) -> float:
    """MI from NumPy's own 2-D histogram, summed with an explicit loop."""
    joint, _, _ = np.histogram2d(a, b, bins=[a_edges, b_edges])
    p = joint / joint.sum()
    pa, pb = p.sum(1), p.sum(0)
    total = 0.0
    for i in range(p.shape[0]):
        for j in range(p.shape[1]):
            if p[i, j] > 0:
                total += p[i, j] * np.log(p[i, j] / (pa[i] * pb[j]))
    return total


def test_project_lidar_matches_cv2():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(3, 40, 400), rng.uniform(-15, 15, 400), rng.uniform(-2, 2, 400)]
    pts[:40, 0] *= -1  # behind the camera
    T = rotate_extrinsic(
        np.array([[0, -1, 0, 0.05], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1.0]]), "y", 3.0
    )
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]])
    proj = project_lidar(pts, T, K, (375, 1242))
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    ref, _ = cv2.projectPoints(pts[proj.index], rvec, T[:3, 3], K, None)
    np.testing.assert_allclose(proj.uv, ref[:, 0], atol=1e-6)
    # the kept set is the shared torch geometry's "inside" set
    uv_t, _, valid = project_points(
        torch.from_numpy(pts)[None], torch.from_numpy(T)[None], torch.from_numpy(K)[None]
    )
    _, inside = pixel_indices(uv_t, valid, 375, 1242)
    np.testing.assert_array_equal(proj.index, np.flatnonzero(inside[0].numpy()))
    assert (proj.index >= 40).all()


def test_mutual_information_matches_reference_and_entropy():
    frame, intensity, grey = _grid_frame(lambda i, rng: i * 255)
    bins = 8
    mi = mutual_information(frame, np.eye(4), bins=bins)
    # grey is a function of intensity (one bin each), so MI = H(intensity bins)
    p = np.bincount((intensity * 8).astype(int), minlength=8) / intensity.size
    entropy = -np.sum(p[p > 0] * np.log(p[p > 0]))
    assert mi == pytest.approx(entropy, abs=1e-9)
    ref = _mi_reference(
        intensity,
        grey.ravel().astype(float),
        np.linspace(0, intensity.max(), bins + 1),
        np.linspace(0, 256, bins + 1),
    )
    assert mi == pytest.approx(ref, abs=1e-9)


def test_mutual_information_near_zero_when_independent_and_batched():
    frame, _, _ = _grid_frame(lambda i, rng: rng.integers(0, 256, i.size))
    assert 0.0 <= mutual_information(frame, np.eye(4), bins=8) < 0.05
    stack = np.stack([np.eye(4), rotate_extrinsic(np.eye(4), "x", 1.0)])
    batched = mutual_information(frame, stack, bins=8)
    assert batched.shape == (2,)
    assert batched[1] == pytest.approx(mutual_information(frame, stack[1], bins=8))
    behind = np.diag([1.0, 1.0, -1.0, 1.0])  # every point behind the camera
    assert mutual_information(frame, behind) == 0.0


def test_depth_discontinuities_hand_made_profile():
    r = np.array([10, 10, 10, 5, 5, 5, 10, 10, 10.3], dtype=float)
    pts = np.c_[r, np.zeros_like(r), np.zeros_like(r)]
    np.testing.assert_array_equal(depth_discontinuities(pts, min_jump=0.5), [3, 5])


def test_edge_score_is_best_where_the_silhouette_meets_the_image_edge():
    h, w = 60, 80
    K = np.array([[50.0, 0, 39.5], [0, 50.0, 29.5], [0, 0, 1]])
    image = np.full((h, w, 3), 255, np.uint8)
    image[:, 20:40] = 0  # a dark pole: steps at columns 19|20 and 39|40
    cam = []
    for row in range(5, 55, 3):  # scan lines: the pole is near, the background far
        for col in range(w):
            z = 5.0 if 20 <= col < 40 else 20.0
            cam.append([(col - K[0, 2]) * z / K[0, 0], (row - K[1, 2]) * z / K[1, 1], z])
    frame = _frame(image, np.array(cam), np.full(len(cam), 0.5), K)
    truth = edge_alignment_score(frame, np.eye(4))
    assert truth >= -1.5
    for degrees in (3.0, -3.0):  # pan by ~2.6 px per degree
        assert edge_alignment_score(frame, rotate_extrinsic(np.eye(4), "y", degrees)) < truth - 1.0
    assert edge_alignment_score(frame, np.diag([1.0, 1, -1, 1])) == -20.0  # nothing in view


def test_rotate_extrinsic_against_rodrigues():
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rng.normal(size=3))[0]
    T[:3, 3] = rng.normal(size=3)
    for i, axis in enumerate("xyz"):
        unit = np.eye(3)[i]
        R_ref = cv2.Rodrigues(unit * np.radians(2.0))[0]
        np.testing.assert_allclose(axis_rotation(axis, 2.0), R_ref, atol=1e-12)
        np.testing.assert_allclose(axis_rotation(i, -2.0), R_ref.T, atol=1e-12)
        out = rotate_extrinsic(T, axis, 2.0)
        X = rng.normal(size=(5, 3))
        np.testing.assert_allclose(
            X @ out[:3, :3].T + out[:3, 3], (X @ T[:3, :3].T + T[:3, 3]) @ R_ref.T, atol=1e-12
        )
    variants = rotated_extrinsics(T, 2.0)
    assert list(variants) == ROTATIONS
    for T_rot in variants.values():
        d = T_rot @ np.linalg.inv(T)
        assert np.degrees(np.arccos((np.trace(d[:3, :3]) - 1) / 2)) == pytest.approx(2.0)
        np.testing.assert_allclose(d[:3, 3], 0, atol=1e-12)
    with pytest.raises(ValueError):
        axis_rotation("w", 1.0)


# ---------------------------------------------------------------- real frames

DATASETS = {
    "odometry_99": lambda d: KittiOdometry(d / "kitti_odometry_from_raw", "99"),
    "object_training": lambda d: KittiObject(d / "kitti_object", "training"),
    "object_training_reduced": lambda d: KittiObject(d / "kitti_object", "training", "velodyne_reduced"),
    "object_testing": lambda d: KittiObject(d / "kitti_object", "testing"),
    "object_testing_reduced": lambda d: KittiObject(d / "kitti_object", "testing", "velodyne_reduced"),
    "object_unknown_image_2": lambda d: KittiObject(d / "kitti_object", "unknown_split", camera="image_2"),
    "object_unknown_image_3": lambda d: KittiObject(d / "kitti_object", "unknown_split", camera="image_3"),
    "raw_2011_09_26": lambda d: KittiRaw(d / "kitti_raw", "2011_09_26", "unknown"),
    "kitti360": lambda d: Kitti360(d / "kitti360", "2013_05_28_drive_unknown_sync"),
}

EDGE_SEPARATES = {
    "odometry_99": True,
    "object_training": True,
    "object_unknown_image_2": True,
    "object_unknown_image_3": True,
    "raw_2011_09_26": True,
    "kitti360": False,  # hedges and trees: Canny edges everywhere
}


@pytest.fixture(scope="module")
def summed_scores(data_root):
    """Per dataset: ``{"mi": {name: sum}, "edge": {name: sum}}`` for the truth and 6 rotations."""
    out = {}
    for key, make in DATASETS.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # unmatched stems in the shared folders
            reader = make(data_root)
        mi = np.zeros(7)
        edge = np.zeros(7)
        for i in range(len(reader)):
            frame = reader[i]
            candidates = np.stack([frame.T_cam_lidar, *rotated_extrinsics(frame.T_cam_lidar, 2.0).values()])
            mi += mutual_information(frame, candidates)
            edge += edge_alignment_score(frame, candidates)
        names = ["truth", *ROTATIONS]
        out[key] = {"mi": dict(zip(names, mi)), "edge": dict(zip(names, edge)), "frames": len(reader)}
    return out


@pytest.mark.real_data
def test_project_lidar_on_a_real_frame_matches_cv2(data_root):
    frame = KittiRaw(data_root / "kitti_raw", "2011_09_26", "unknown")[0]
    proj = project_lidar(frame.points, frame.T_cam_lidar, frame.K, frame.image_size)
    assert proj.index.size >= 15_000
    T = frame.T_cam_lidar
    ref, _ = cv2.projectPoints(
        frame.points[proj.index, :3].astype(np.float64), cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], frame.K, None
    )
    # cv2 rebuilds R from its Rodrigues vector, i.e. re-orthonormalises KITTI's 7-digit R:
    # that alone moves pixels by ~1e-5.
    np.testing.assert_allclose(proj.uv, ref[:, 0], atol=1e-3)


@pytest.mark.real_data
@pytest.mark.parametrize("dataset", list(DATASETS))
def test_mutual_information_ranks_the_truth_first(summed_scores, dataset):
    scores = summed_scores[dataset]["mi"]
    for name in ROTATIONS:
        assert scores["truth"] > scores[name], (dataset, name, scores)


@pytest.mark.real_data
@pytest.mark.parametrize("dataset", list(EDGE_SEPARATES))
def test_edge_score_separates_except_on_kitti360(summed_scores, dataset):
    scores = summed_scores[dataset]["edge"]
    beaten_by = [name for name in ROTATIONS if scores[name] >= scores["truth"]]
    if EDGE_SEPARATES[dataset]:
        assert beaten_by == [], (dataset, scores)
    else:
        # measured: -x, -y and +z all score at least as well as the truth on KITTI-360
        assert len(beaten_by) >= 1, (dataset, scores)
        mi = summed_scores[dataset]["mi"]
        assert all(mi["truth"] > mi[name] for name in ROTATIONS)
