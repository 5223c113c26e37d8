"""Procedural street scenes, the frames: determinism and the frame source interface, ground truth
by construction, KITTI-like realism bounds, the rig rotation spread and depth camera images.

Ray casting: ``test_data_synthetic_raycast.py``; writing scenes to disk (the KITTI object layout,
the scene cache, ``dxq make-synthetic``): ``test_data_synthetic_disk.py``."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dxq_lightning.baselines.alignment import edge_alignment_score, project_lidar, rotated_extrinsics
from dxq_lightning.data.synthetic import SyntheticScenes, generate_sample
from dxq_lightning.data.synthetic import materials as mat
from dxq_lightning.data.synthetic.lidar import MAX_RANGE
from dxq_lightning.data.synthetic.rig import AXES_CAM_FROM_LIDAR, CAMERA_CENTER_IN_LIDAR, KITTI_FOCAL

SMALL = (64, 208)


# ---------------------------------------------------------------- frame source and determinism


def test_same_seed_and_index_give_byte_identical_frames():
    a = SyntheticScenes(3, seed=7, image_size=SMALL, scan="fov")
    b = SyntheticScenes(3, seed=7, image_size=SMALL, scan="fov")
    frames_a = [a[i] for i in range(3)]
    frames_b = [b[i] for i in (2, 1, 0)][::-1]  # another access order
    for fa, fb in zip(frames_a, frames_b):
        assert fa.image.tobytes() == fb.image.tobytes()
        assert fa.points.tobytes() == fb.points.tobytes()
        assert fa.K.tobytes() == fb.K.tobytes() and fa.T_cam_lidar.tobytes() == fb.T_cam_lidar.tobytes()
    other = SyntheticScenes(3, seed=8, image_size=SMALL, scan="fov")[0]
    assert other.image.tobytes() != frames_a[0].image.tobytes()
    assert not np.array_equal(other.T_cam_lidar, frames_a[0].T_cam_lidar)
    assert frames_a[0].points.shape != frames_a[1].points.shape or not np.array_equal(
        frames_a[0].points, frames_a[1].points
    )


def test_frame_source_interface():
    scenes = SyntheticScenes(4, seed=2, image_size=SMALL, scan="fov")
    assert len(scenes) == 4
    assert scenes.frame_ids == [f"synthetic/s2/{i:06d}" for i in range(4)]
    last = scenes[-1]
    assert last.frame_id == "synthetic/s2/000003" and last.camera == "image_2"
    assert last.image.shape == (*SMALL, 3) and last.image.dtype == np.uint8
    assert last.points.dtype == np.float32 and last.points.shape[1] == 4
    assert [f.frame_id for f in scenes[1:3]] == scenes.frame_ids[1:3]
    with pytest.raises(IndexError):
        scenes[4]
    with pytest.raises(ValueError, match="scan"):
        SyntheticScenes(2, scan="half")
    with pytest.raises(ValueError, match="image_size"):
        SyntheticScenes(2, image_size=(4, 4))


def test_camera_view_scan_is_the_full_scan_restricted_to_the_camera():
    fov = generate_sample(4, 1, SMALL, "fov").frame
    full = generate_sample(4, 1, SMALL, "full").frame
    rows_full = {p.tobytes() for p in full.points}
    rows_fov = [p.tobytes() for p in fov.points]
    assert all(r in rows_full for r in rows_fov)  # same rays, same hashed noise
    inside = project_lidar(full.points, full.T_cam_lidar, full.K, SMALL)
    fov_set = set(rows_fov)
    assert all(full.points[i].tobytes() in fov_set for i in inside.index)
    assert len(fov.points) < 0.4 * len(full.points)


# ---------------------------------------------------------------- ground truth by construction


def test_lidar_points_and_camera_depth_agree_where_they_see_the_same_surface():
    for index in range(3):
        sample = generate_sample(5, index, (128, 416), "fov")
        f = sample.frame
        proj = project_lidar(f.points, f.T_cam_lidar, f.K, f.image_size)
        rows, cols = proj.pixel[:, 1], proj.pixel[:, 0]
        same = (sample.camera.prim[rows, cols] == sample.scan.prim[proj.index]) & ~np.isin(
            sample.scan.material[proj.index], mat.TRANSPARENT
        )
        assert same.mean() > 0.85
        cam_depth = sample.camera.depth[rows, cols]
        rel = np.abs(proj.depth[same] - cam_depth[same]) / cam_depth[same]
        assert np.median(rel) < 0.01
        # and the wrong extrinsic does not agree: a 2-degree pan moves points off their surfaces
        wrong = rotated_extrinsics(f.T_cam_lidar, 2.0)["+y"]
        proj_w = project_lidar(f.points, wrong, f.K, f.image_size)
        same_w = sample.camera.prim[proj_w.pixel[:, 1], proj_w.pixel[:, 0]] == sample.scan.prim[proj_w.index]
        assert same_w.mean() < same.mean() - 0.05


def test_edge_alignment_prefers_the_true_extrinsic():
    """Measured with seeds 0-2 (80 frames at 375 x 1242): the truth beats all six +-2 degree
    rotations on 86 % of frames and 97 % of the single comparisons (the shared real KITTI
    frames: 19 of 26 frames). Asserted here on ten frames."""
    scenes = SyntheticScenes(10, seed=0, image_size=(375, 1242), scan="fov")
    wins, comparisons = 0, 0
    for frame in scenes:
        candidates = np.stack([frame.T_cam_lidar, *rotated_extrinsics(frame.T_cam_lidar, 2.0).values()])
        score = edge_alignment_score(frame, candidates)
        wins += bool(score[0] > score[1:].max())
        comparisons += int((score[0] > score[1:]).sum())
    assert wins >= 9
    assert comparisons >= 0.95 * 60


def test_rig_is_kitti_like_and_varies_per_frame():
    Ks, Ts = [], []
    for i in range(12):
        f = generate_sample(6, i, (188, 621), "fov").frame
        Ks.append(f.K)
        Ts.append(f.T_cam_lidar)
    Ks, Ts = np.array(Ks), np.array(Ts)
    np.testing.assert_allclose(Ks[:, 0, 0], KITTI_FOCAL * 621 / 1242, rtol=0.021)
    np.testing.assert_array_equal(Ks[:, 0, 0], Ks[:, 1, 1])
    centres = -np.einsum("nji,nj->ni", Ts[:, :3, :3], Ts[:, :3, 3])  # camera centre in the LiDAR frame
    assert np.all(np.abs(centres - CAMERA_CENTER_IN_LIDAR) <= 0.04 + 1e-12)
    angles = [
        math.degrees(math.acos(np.clip((np.trace(AXES_CAM_FROM_LIDAR.T @ T[:3, :3]) - 1) / 2, -1, 1)))
        for T in Ts
    ]
    assert max(angles) < 2.7 and np.std(angles) > 0.1  # about a degree, never the same twice
    assert centres.std(axis=0).min() > 0.005
    np.testing.assert_allclose(
        Ts[:, :3, :3] @ Ts[:, :3, :3].transpose(0, 2, 1), np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-11
    )


def test_intensity_follows_the_material_but_is_not_the_grey_level():
    per_material: dict[int, list[float]] = {}
    grey_pairs = []
    for index in range(3):
        sample = generate_sample(9, index, (188, 621), "fov")
        f = sample.frame
        for m in np.unique(sample.scan.material):
            per_material.setdefault(int(m), []).extend(f.points[sample.scan.material == m, 3])
        proj = project_lidar(f.points, f.T_cam_lidar, f.K, f.image_size)
        grey = cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY)[proj.pixel[:, 1], proj.pixel[:, 0]]
        grey_pairs.append(np.c_[f.points[proj.index, 3], grey])
    mean = {m: float(np.mean(v)) for m, v in per_material.items()}
    assert mean[mat.PAINT] > mean[mat.ASPHALT] + 0.15  # lane markings stand out in both
    if mat.LEAVES in mean:
        assert mean[mat.LEAVES] > mean[mat.ASPHALT]  # bright at 905 nm, dark in the visible
    pairs = np.concatenate(grey_pairs)
    corr = np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1]
    assert -0.5 < corr < 0.8


# ---------------------------------------------------------------- realism bounds


def test_full_kitti_size_frames_are_in_kittis_range():
    for index in range(2):
        sample = generate_sample(0, index, (375, 1242), "full")
        f = sample.frame
        n_inside = len(project_lidar(f.points, f.T_cam_lidar, f.K, f.image_size).index)
        assert 100_000 <= len(f.points) <= 130_000
        assert 15_000 <= n_inside <= 30_000
        xyz, intensity = f.points[:, :3].astype(np.float64), f.points[:, 3]
        assert intensity.min() >= 0.0 and intensity.max() <= 1.0
        assert 0.1 < np.median(intensity) < 0.4
        r = np.linalg.norm(xyz, axis=1)
        elevation = np.degrees(np.arcsin(xyz[:, 2] / r))
        assert r.max() <= MAX_RANGE + 0.1 and r.min() > 1.0
        assert -26.0 < elevation.min() < -23.0 and 1.0 < elevation.max() < 3.5
        assert (
            np.isin(np.unique(sample.scan.beam), np.arange(64)).all()
            and len(np.unique(sample.scan.beam)) == 64
        )
        # the road is 1.73 m below the LiDAR
        near_road = (sample.scan.material == mat.ASPHALT) & (r < 10)
        assert abs(np.median(xyz[near_road, 2]) + 1.73) < 0.08
        grey = cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY)
        assert 50 < grey.mean() < 190 and grey.std() > 30
        assert (grey >= 250).mean() < 0.35 and (grey <= 5).mean() < 0.2
        assert all(f.image[..., c].std() > 20 for c in range(3))
        edges = cv2.Canny(cv2.GaussianBlur(grey, (5, 5), 1.0), 50, 150)
        assert 0.005 < (edges > 0).mean() < 0.2


# ---------------------------------------------------------------- rig rotation spread and depth images


def test_rig_rotation_spread_scales_only_the_true_camera_rotation():
    from scipy.spatial.transform import Rotation

    from dxq_lightning.data.synthetic.rig import AXES_CAM_FROM_LIDAR, RIG_ROTATION_DEG

    def turn_deg(T):  # the camera's turn about the LiDAR-frame axes, as the generator draws it
        R_lidar_cam = T[:3, :3].T
        return Rotation.from_matrix(R_lidar_cam @ AXES_CAM_FROM_LIDAR).as_euler("ZYX", degrees=True)[::-1]

    nominal = SyntheticScenes(6, seed=9, image_size=(64, 208), scan="fov")
    wide = SyntheticScenes(6, seed=9, image_size=(64, 208), scan="fov", rig_rotation_deg=5 * RIG_ROTATION_DEG)
    for i in range(6):
        a, b = nominal.sample(i), wide.sample(i)
        # the same draws, five times larger (none clipped for this seed); the scene is unchanged
        np.testing.assert_allclose(
            turn_deg(b.frame.T_cam_lidar), 5 * turn_deg(a.frame.T_cam_lidar), rtol=1e-6, atol=1e-6
        )
        np.testing.assert_array_equal(a.scene.T_world_lidar, b.scene.T_world_lidar)
        np.testing.assert_array_equal(a.frame.K, b.frame.K)
    assert max(np.abs(turn_deg(wide.sample(i).frame.T_cam_lidar)).max() for i in range(6)) > 2.0
    with pytest.raises(ValueError, match="rig_rotation_deg"):
        SyntheticScenes(2, rig_rotation_deg=-1)


def test_a_wide_rig_still_sees_consistent_surfaces():
    sample = generate_sample(5, 0, (128, 416), "fov", rig_rotation_deg=4.0)
    f = sample.frame
    proj = project_lidar(f.points, f.T_cam_lidar, f.K, f.image_size)
    same = (
        sample.camera.prim[proj.pixel[:, 1], proj.pixel[:, 0]] == sample.scan.prim[proj.index]
    ) & ~np.isin(sample.scan.material[proj.index], mat.TRANSPARENT)
    assert len(proj.index) > 1000 and same.mean() > 0.85


def test_depth_camera_image_encodes_the_camera_depth_and_changes_nothing_else(tmp_path):
    photo = generate_sample(5, 1, (64, 208), "fov")
    depth = generate_sample(5, 1, (64, 208), "fov", camera_image="depth")
    np.testing.assert_array_equal(photo.frame.points, depth.frame.points)
    np.testing.assert_array_equal(photo.frame.T_cam_lidar, depth.frame.T_cam_lidar)
    np.testing.assert_array_equal(photo.camera.depth, depth.camera.depth)
    image, z = depth.frame.image, depth.camera.depth
    assert (
        image.dtype == np.uint8
        and (image[..., 0] == image[..., 1]).all()
        and (image[..., 1] == image[..., 2]).all()
    )
    assert (image[z == 0] == 0).all()  # the sky is black
    # the grey level is the documented sqrt(2 m / z): invert it and get the depth back
    grey = image[..., 0].astype(np.float64)
    mid = (grey > 20) & (grey < 250)
    assert mid.sum() > 1000
    z_back = 2.0 / (grey[mid] / 255.0) ** 2
    assert np.median(np.abs(z_back - z[mid]) / z[mid]) < 0.01
    assert (grey[(z > 0) & (z <= 2.0)] == 255).all()
    assert not np.array_equal(photo.frame.image, image)
    with pytest.raises(ValueError, match="camera_image"):
        SyntheticScenes(2, camera_image="clay")
    # the cache recipe records the option, so a photo cache is not reused for depth images
    from dxq_lightning.data.sources import SourceConfig, build_source, check_source_config

    cfg = SourceConfig(
        kind="synthetic", root=str(tmp_path / "c"), num_frames=1, seed=5, render_size=[64, 208]
    )
    build_source(cfg)
    photo_marker = (tmp_path / "c" / "COMPLETE").read_text()
    cached = build_source(SourceConfig(**{**cfg.__dict__, "camera_image": "depth"}))
    assert (tmp_path / "c" / "COMPLETE").read_text() != photo_marker
    assert (cached[0].image[..., 0] == cached[0].image[..., 2]).all()
    with pytest.raises(ValueError, match=r"data\.train\.camera_image"):
        check_source_config(SourceConfig(kind="synthetic", camera_image="clay"), "data.train")



@pytest.mark.parametrize("rig", ["kitti", "random"])
def test_shared_rig_gives_every_frame_frame_zeros_rig(rig):
    """``shared_rig``: one physical rig in many scenes -- every frame has frame 0's K and true extrinsic
    (of the set drawn per frame), while the scenes, and so the images and scans, differ."""
    own = SyntheticScenes(3, seed=41, image_size=(48, 160), scan="fov", rig=rig, pixel_budget=64 * 160)
    shared = SyntheticScenes(3, seed=41, image_size=(48, 160), scan="fov", rig=rig, pixel_budget=64 * 160,
                             shared_rig=True)  # fmt: skip
    first = own[0]
    for i in range(3):
        frame = shared[i]
        np.testing.assert_array_equal(frame.K, first.K)
        np.testing.assert_array_equal(frame.T_cam_lidar, first.T_cam_lidar)
        assert shared.image_size_of(i) == own.image_size_of(0)
    # without sharing the rig differs between frames, and the scenes differ either way
    assert not np.array_equal(own[1].T_cam_lidar, first.T_cam_lidar)
    assert not np.array_equal(shared[1].image, shared[0].image)
    np.testing.assert_array_equal(shared[0].image, first.image)  # frame 0 is the same frame
    assert "shared_rig=True" in repr(shared) and "shared_rig" not in repr(own)
