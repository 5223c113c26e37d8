"""KITTI / KITTI-360 readers: layouts, calibration formulas, stereo baseline, real frames.

The calibration references are computed here from the text files with plain NumPy
(``np.array(line.split()[1:], float)``), independently of ``dxq_lightning.data.io``;
the in-image counts use the torch projection of ``dxq_lightning.geometry``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import dxq_lightning.data.io as dio
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.kitti import (
    KITTI_ODOMETRY_TEST_SEQUENCES,
    KITTI_ODOMETRY_TRAIN_SEQUENCES,
    KittiObject,
    KittiOdometry,
    KittiRaw,
)
from dxq_lightning.data.kitti360 import Kitti360, kitti360_sequence_name
from dxq_lightning.geometry import pixel_indices, project_points

KITTI360_SEQ = "2013_05_28_drive_unknown_sync"


# ---------------------------------------------------------------- independent references


def _calib(path: Path) -> dict[str, np.ndarray]:
    """Every numeric ``key: values`` line of a calibration file, parsed by hand."""
    out = {}
    for line in Path(path).read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            out[key.strip()] = np.array(rest.split(), dtype=np.float64)
        except ValueError:  # calib_time and friends
            pass
    return out


def _h(M: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[: M.shape[0], : M.shape[1]] = M
    return T


def _reference_projection(frame: Frame, P_total: np.ndarray) -> np.ndarray:
    """``(N, 3)`` homogeneous pixels ``P_total @ [x y z 1]`` of the official formula."""
    X = np.c_[frame.points[:, :3].astype(np.float64), np.ones(len(frame.points))]
    return X @ P_total.T


def _assert_projection_matches(frame: Frame, P_total: np.ndarray) -> None:
    """``K @ T[:3]`` must equal the official ``3x4`` projection (up to its scale)."""
    ours = frame.K @ frame.T_cam_lidar[:3]
    np.testing.assert_allclose(ours, P_total, rtol=0, atol=1e-9 * np.abs(P_total).max())
    # and the pixels of a few points agree
    X = np.c_[frame.points[:50, :3], np.ones(50)]
    a, b = X @ ours.T, X @ P_total.T
    np.testing.assert_allclose(a[:, :2] / a[:, 2:], b[:, :2] / b[:, 2:], atol=1e-6)


def _count_inside(frame: Frame) -> int:
    """Points with z > 0.1 m landing inside the image, via the shared torch geometry."""
    pts = torch.from_numpy(frame.points[:, :3].astype(np.float64))[None]
    uv, _, valid = project_points(
        pts, torch.from_numpy(frame.T_cam_lidar)[None], torch.from_numpy(frame.K)[None]
    )
    _, inside = pixel_indices(uv, valid, *frame.image_size)
    return int(inside.sum())


def _check_frame(frame: Frame, scan_path: Path, image_path: Path, frame_id: str, camera: str) -> None:
    assert frame.frame_id == frame_id and frame.camera == camera
    ref_points = np.fromfile(scan_path, dtype=np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(frame.points, ref_points)
    ref_image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(frame.image, ref_image)
    assert frame.image.dtype == np.uint8 and frame.points.dtype == np.float32
    assert frame.K.dtype == np.float64 and frame.T_cam_lidar.dtype == np.float64


def _quiet(fn, *args, **kwargs):
    """Build a reader whose shared-data folder holds unmatched stems (warned about)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args, **kwargs)


# ---------------------------------------------------------------- constants, names


def test_odometry_protocol_constants():
    assert KITTI_ODOMETRY_TEST_SEQUENCES == ["00"]
    assert KITTI_ODOMETRY_TRAIN_SEQUENCES == [f"{i:02d}" for i in range(1, 22)]
    assert not set(KITTI_ODOMETRY_TEST_SEQUENCES) & set(KITTI_ODOMETRY_TRAIN_SEQUENCES)


def test_kitti360_sequence_names():
    assert kitti360_sequence_name("0000") == "2013_05_28_drive_0000_sync"
    assert kitti360_sequence_name(9) == "2013_05_28_drive_0009_sync"
    assert kitti360_sequence_name(KITTI360_SEQ) == KITTI360_SEQ


def test_split_projection_reproduces_P():
    rng = np.random.default_rng(0)
    K = np.array([[700.0, 0.3, 600.0], [0.0, 710.0, 180.0], [0.0, 0.0, 1.0]])
    t = np.array([-0.54, 0.004, 0.003])
    P = K @ np.c_[np.eye(3), t]
    K_out, offset = dio.split_projection(P)
    np.testing.assert_allclose(K_out, K)
    np.testing.assert_allclose(offset[:3, 3], t, atol=1e-12)
    X = np.c_[rng.normal(size=(20, 3)) + [0, 0, 10], np.ones(20)]
    np.testing.assert_allclose(X @ (K_out @ offset[:3]).T, X @ P.T, atol=1e-9)


# ---------------------------------------------------------------- synthetic layout, no real data


def _write_png(path: Path, h: int = 30, w: int = 40) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 2] = 200  # red in BGR order, so RGB output has it in channel 0
    assert cv2.imwrite(str(path), img)


def _write_bin(path: Path, n: int = 10) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.c_[np.linspace(5, 10, n), np.zeros(n), np.zeros(n), np.full(n, 0.5)].astype(np.float32)
    pts.tofile(path)


def _fmt(a) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(a))


def test_odometry_keeps_the_stereo_baseline_synthetic(tmp_path):
    K = np.array([[30.0, 0, 20.0], [0, 30.0, 15.0], [0, 0, 1.0]])
    P3 = K @ np.c_[np.eye(3), [-0.54, 0.01, 0.002]]
    Tr = np.array([[0, -1, 0, 0.1], [0, 0, -1, -0.05], [1, 0, 0, -0.3]], dtype=float)
    seq = tmp_path / "sequences" / "07"
    seq.mkdir(parents=True)
    (seq / "calib.txt").write_text(
        f"P2: {_fmt(K @ np.c_[np.eye(3), np.zeros(3)])}\nP3: {_fmt(P3)}\nTr: {_fmt(Tr)}\n"
    )
    for stem in ("000000", "000001"):
        _write_bin(seq / "velodyne" / f"{stem}.bin")
        _write_png(seq / "image_3" / f"{stem}.png")
    reader = KittiOdometry(tmp_path, [7], camera="image_3")
    assert reader.frame_ids == ["07/000000", "07/000001"] and len(reader) == 2
    frame = reader[-1]
    assert frame.frame_id == "07/000001" and frame.camera == "image_3"
    np.testing.assert_allclose(frame.K, K)
    np.testing.assert_allclose(frame.K @ frame.T_cam_lidar[:3], P3 @ _h(Tr), atol=1e-9)
    assert frame.image[0, 0].tolist() == [200, 0, 0]  # RGB, not BGR
    with pytest.raises(IndexError):
        reader[2]


def test_readers_are_lazy(tmp_path, monkeypatch):
    seq = tmp_path / "sequences" / "00"
    seq.mkdir(parents=True)
    P = _fmt(np.array([[30.0, 0, 20, 0], [0, 30, 15, 0], [0, 0, 1, 0]]))
    (seq / "calib.txt").write_text(f"P2: {P}\nTr: {_fmt(np.eye(4)[:3])}\n")
    for stem in ("000000", "000001", "000002"):
        _write_bin(seq / "velodyne" / f"{stem}.bin")
        _write_png(seq / "image_2" / f"{stem}.png")
    calls = []
    real_bin, real_img = dio.read_velodyne_bin, dio.read_image_rgb
    monkeypatch.setattr(dio, "read_velodyne_bin", lambda p: calls.append(p) or real_bin(p))
    monkeypatch.setattr(dio, "read_image_rgb", lambda p: calls.append(p) or real_img(p))
    reader = KittiOdometry(tmp_path, "00")
    assert calls == [] and len(reader) == 3
    reader[1]
    assert [Path(c).name for c in calls] == ["000001.png", "000001.bin"]


# ---------------------------------------------------------------- real frames


@pytest.mark.real_data
def test_odometry_real(data_root):
    root = data_root / "kitti_odometry_from_raw"
    reader = KittiOdometry(root, ["99"])
    seq = root / "sequences" / "99"
    assert reader.frame_ids == [f"99/{i:06d}" for i in range(5)]
    c = _calib(seq / "calib.txt")
    P_total = c["P2"].reshape(3, 4) @ _h(c["Tr"].reshape(3, 4))
    for i in (0, 4):
        frame = reader[i]
        _check_frame(
            frame,
            seq / "velodyne" / f"{i:06d}.bin",
            seq / "image_2" / f"{i:06d}.png",
            f"99/{i:06d}",
            "image_2",
        )
        _assert_projection_matches(frame, P_total)
        assert _count_inside(frame) >= 15_000


@pytest.mark.real_data
def test_odometry_layout_equals_raw(data_root):
    """Sequence 99 frames 000000-000004 are raw frames 0000000000-0000000004."""
    odo = KittiOdometry(data_root / "kitti_odometry_from_raw", "99")
    raw = KittiRaw(data_root / "kitti_raw", "2011_09_26", "unknown")
    for i in range(len(odo)):
        a, b = odo[i], raw[i]
        np.testing.assert_allclose(a.T_cam_lidar, b.T_cam_lidar, rtol=0, atol=1e-6)
        np.testing.assert_allclose(a.K, b.K, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.image, b.image)


@pytest.mark.real_data
def test_raw_real(data_root):
    reader = KittiRaw(data_root / "kitti_raw", "2011_09_26", "unknown", camera="image_02")
    drive = data_root / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_unknown_sync"
    assert len(reader) == 20
    assert reader.frame_ids[3] == "2011_09_26_drive_unknown_sync/0000000003"
    cam = _calib(data_root / "kitti_raw" / "2011_09_26" / "calib_cam_to_cam.txt")
    velo = _calib(data_root / "kitti_raw" / "2011_09_26" / "calib_velo_to_cam.txt")
    velo_to_cam = _h(np.c_[velo["R"].reshape(3, 3), velo["T"]])
    P_total = cam["P_rect_02"].reshape(3, 4) @ _h(cam["R_rect_00"].reshape(3, 3)) @ velo_to_cam
    for i in (0, 19):
        frame = reader[i]
        stem = f"{i:010d}"
        _check_frame(
            frame,
            drive / "velodyne_points" / "data" / f"{stem}.bin",
            drive / "image_02" / "data" / f"{stem}.png",
            reader.frame_ids[i],
            "image_02",
        )
        assert frame.image_size == (375, 1242)  # S_rect_02
        _assert_projection_matches(frame, P_total)
        assert _count_inside(frame) >= 15_000


@pytest.mark.real_data
def test_object_training_full_scans_real(data_root):
    reader = _quiet(KittiObject, data_root / "kitti_object", "training", "velodyne", "image_2")
    split = data_root / "kitti_object" / "training"
    assert reader.frame_ids == [f"training/{s}" for s in ("000000", "000001", "000002", "000114")]
    for i, stem in enumerate(("000000", "000001", "000002", "000114")):
        frame = reader[i]
        _check_frame(
            frame,
            split / "velodyne" / f"{stem}.bin",
            split / "image_2" / f"{stem}.png",
            f"training/{stem}",
            "image_2",
        )
        c = _calib(split / "calib" / f"{stem}.txt")
        P_total = (
            c["P2"].reshape(3, 4) @ _h(c["R0_rect"].reshape(3, 3)) @ _h(c["Tr_velo_to_cam"].reshape(3, 4))
        )
        _assert_projection_matches(frame, P_total)
        assert _count_inside(frame) >= 15_000
    assert reader[0].image_size == (370, 1224)  # object images vary in size


@pytest.mark.real_data
@pytest.mark.parametrize("split", ["training", "testing"])
def test_object_reduced_scans_real(data_root, split):
    """``velodyne_reduced`` holds only camera-2 frustum points: nearly all land in the image."""
    reader = _quiet(KittiObject, data_root / "kitti_object", split, velodyne="velodyne_reduced")
    assert len(reader) >= 1
    for i in range(len(reader)):
        frame = reader[i]
        assert _count_inside(frame) > 0.99 * len(frame.points)


@pytest.mark.real_data
def test_object_unknown_split_stereo_baseline(data_root):
    """image_3's extrinsic is image_2's shifted along camera x by the P2/P3 offset difference."""
    root = data_root / "kitti_object"
    left = KittiObject(root, "unknown_split", camera="image_2")[0]
    right = KittiObject(root, "unknown_split", camera="image_3")[0]
    assert left.frame_id == right.frame_id == "unknown_split/000001"
    assert _count_inside(left) >= 15_000 and _count_inside(right) >= 15_000

    c = _calib(root / "unknown_split" / "calib" / "000001.txt")
    P2, P3 = c["P2"].reshape(3, 4), c["P3"].reshape(3, 4)

    # By hand: P = K [I | t] with K upper triangular, so t_z = p_z, t_y = (p_y - cy t_z) / fy,
    # t_x = (p_x - cx t_z) / fx  (the skew is zero in KITTI).
    def offset(P):
        fx, cx, fy, cy = P[0, 0], P[0, 2], P[1, 1], P[1, 2]
        tz = P[2, 3]
        return np.array([(P[0, 3] - cx * tz) / fx, (P[1, 3] - cy * tz) / fy, tz])

    expected = offset(P3) - offset(P2)
    relative = right.T_cam_lidar @ np.linalg.inv(left.T_cam_lidar)
    np.testing.assert_allclose(relative[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(relative[:3, 3], expected, atol=1e-9)
    assert -0.56 < relative[0, 3] < -0.52  # colour-camera baseline, ~0.53 m, right camera at -x
    assert np.abs(relative[1:3, 3]).max() < 0.01
    np.testing.assert_allclose(right.K, left.K)


@pytest.mark.real_data
def test_kitti360_real(data_root):
    root = data_root / "kitti360"
    reader = Kitti360(root, KITTI360_SEQ)
    assert len(reader) == 15 and reader.frame_ids[0] == f"{KITTI360_SEQ}/0000003000"
    persp = _calib(root / "calibration" / "perspective.txt")
    cam_to_velo = _h(np.loadtxt(root / "calibration" / "calib_cam_to_velo.txt").reshape(3, 4))
    P_total = (
        persp["P_rect_00"].reshape(3, 4) @ _h(persp["R_rect_00"].reshape(3, 3)) @ np.linalg.inv(cam_to_velo)
    )
    for i in (0, 14):
        frame = reader[i]
        stem = f"{3000 + i:010d}"
        _check_frame(
            frame,
            root / "data_3d_raw" / KITTI360_SEQ / "velodyne_points" / "data" / f"{stem}.bin",
            root / "data_2d_raw" / KITTI360_SEQ / "image_00" / "data_rect" / f"{stem}.png",
            f"{KITTI360_SEQ}/{stem}",
            "image_00",
        )
        assert frame.image_size == (376, 1408)
        _assert_projection_matches(frame, P_total)
        assert _count_inside(frame) >= 15_000


def _kitti360_mirror(data_root: Path, tmp_path: Path, sequence: str, cameras=("image_00",)) -> Path:
    """A KITTI-360 layout of symlinks to the shared frames (nothing is copied)."""
    src = data_root / "kitti360"
    dst = tmp_path / "kitti360"
    (dst / "data_2d_raw" / sequence).mkdir(parents=True)
    (dst / "data_3d_raw").mkdir(parents=True)
    (dst / "calibration").symlink_to(src / "calibration", target_is_directory=True)
    (dst / "data_3d_raw" / sequence).symlink_to(src / "data_3d_raw" / KITTI360_SEQ, target_is_directory=True)
    for cam in cameras:
        (dst / "data_2d_raw" / sequence / cam).symlink_to(
            src / "data_2d_raw" / KITTI360_SEQ / "image_00", target_is_directory=True
        )
    return dst


@pytest.mark.real_data
def test_kitti360_short_sequence_name(data_root, tmp_path):
    root = _kitti360_mirror(data_root, tmp_path, "2013_05_28_drive_0000_sync")
    reader = Kitti360(root, "0000")
    assert len(reader) == 15
    assert reader.frame_ids[0] == "2013_05_28_drive_0000_sync/0000003000"


@pytest.mark.real_data
def test_kitti360_image_01_calibration(data_root, tmp_path):
    """image_01 chains cam1 -> pose -> cam0 -> velo; it must agree with the stereo-rectified
    formula ``offset(P_rect_01) @ R_rect_00 @ inv(T_cam0_to_velo)`` (which ignores cam_to_pose).

    Only the calibration is checked: the mirror's image_01 folder holds image_00's pictures.
    """
    root = _kitti360_mirror(data_root, tmp_path, KITTI360_SEQ, cameras=("image_00", "image_01"))
    right = Kitti360(root, KITTI360_SEQ, camera="image_01")[0]
    left = Kitti360(root, KITTI360_SEQ, camera="image_00")[0]
    persp = _calib(root / "calibration" / "perspective.txt")
    cam_to_velo = _h(np.loadtxt(root / "calibration" / "calib_cam_to_velo.txt").reshape(3, 4))
    P01 = persp["P_rect_01"].reshape(3, 4)
    np.testing.assert_allclose(right.K, P01[:, :3])
    stereo = np.eye(4)
    stereo[0, 3] = P01[0, 3] / P01[0, 0]  # -0.594 m
    rectified = stereo @ _h(persp["R_rect_00"].reshape(3, 3)) @ np.linalg.inv(cam_to_velo)
    d = np.linalg.inv(right.T_cam_lidar) @ rectified
    angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    assert np.linalg.norm(d[:3, 3]) < 1e-3 and angle < 0.1
    baseline = right.T_cam_lidar @ np.linalg.inv(left.T_cam_lidar)
    assert -0.60 < baseline[0, 3] < -0.59
