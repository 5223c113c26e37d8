"""Bad input gives a DataError that names the path and the problem (small hand-made files)."""

from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import read_calib_text, read_image_rgb, read_velodyne_bin
from dxq_lightning.data.kitti import KittiObject, KittiOdometry, KittiRaw
from dxq_lightning.data.kitti360 import Kitti360

K = np.array([[30.0, 0.0, 20.0], [0.0, 30.0, 15.0], [0.0, 0.0, 1.0]])
LIDAR_TO_CAM = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.0], [1, 0, 0, 0.0]], dtype=float)
H, W = 30, 40


def _fmt(a) -> str:
    return " ".join(f"{v:.9e}" for v in np.ravel(a))


def _png(path: Path, h: int = H, w: int = W) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((h, w, 3), 90, np.uint8))
    return path


def _bin(path: Path, points=None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if points is None:  # in front of the camera (LiDAR x forward)
        points = [[5.0, 0.0, 0.0, 0.3], [8.0, 1.0, 0.5, 0.6]]
    np.asarray(points, dtype=np.float32).tofile(path)
    return path


def _P(offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    return K @ np.c_[np.eye(3), offset]


def _odometry(root: Path, calib: str | None = None, stems=("000000",)) -> Path:
    seq = root / "sequences" / "00"
    seq.mkdir(parents=True, exist_ok=True)
    default = f"P2: {_fmt(_P())}\nP3: {_fmt(_P((-0.5, 0, 0)))}\nTr: {_fmt(LIDAR_TO_CAM)}\n"
    (seq / "calib.txt").write_text(calib or default)
    for stem in stems:
        _bin(seq / "velodyne" / f"{stem}.bin")
        _png(seq / "image_2" / f"{stem}.png")
    return seq


def _object(root: Path, image_size=(H, W)) -> Path:
    split = root / "training"
    _bin(split / "velodyne" / "000000.bin")
    _png(split / "image_2" / "000000.png", *image_size)
    (split / "calib").mkdir(parents=True)
    (split / "calib" / "000000.txt").write_text(
        f"P2: {_fmt(_P())}\nR0_rect: {_fmt(np.eye(3))}\nTr_velo_to_cam: {_fmt(LIDAR_TO_CAM)}\n"
    )
    return split


def _raw(root: Path, s_rect=(W, H)) -> Path:
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    _bin(drive / "velodyne_points" / "data" / "0000000000.bin")
    _png(drive / "image_02" / "data" / "0000000000.png")
    (date / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        f"S_rect_02: {_fmt(s_rect)}\nR_rect_00: {_fmt(np.eye(3))}\nP_rect_02: {_fmt(_P())}\n"
    )
    (date / "calib_velo_to_cam.txt").write_text(
        f"R: {_fmt(LIDAR_TO_CAM[:, :3])}\nT: {_fmt(LIDAR_TO_CAM[:, 3])}\n"
    )
    return date


def _kitti360(root: Path, s_rect=(W, H), with_pose=True) -> Path:
    seq = "2013_05_28_drive_0000_sync"
    for cam in ("image_00", "image_01"):
        _png(root / "data_2d_raw" / seq / cam / "data_rect" / "0000000000.png")
    _bin(root / "data_3d_raw" / seq / "velodyne_points" / "data" / "0000000000.bin")
    calib = root / "calibration"
    calib.mkdir(parents=True)
    lines = []
    for n in ("00", "01"):
        lines += [
            f"S_rect_{n}: {_fmt(s_rect)}",
            f"R_rect_{n}: {_fmt(np.eye(3))}",
            f"P_rect_{n}: {_fmt(_P())}",
        ]
    (calib / "perspective.txt").write_text("\n".join(lines) + "\n")
    cam_to_velo = np.linalg.inv(np.vstack([LIDAR_TO_CAM, [0, 0, 0, 1]]))[:3]
    (calib / "calib_cam_to_velo.txt").write_text(_fmt(cam_to_velo) + "\n")
    if with_pose:
        (calib / "calib_cam_to_pose.txt").write_text(
            f"image_00: {_fmt(np.eye(4)[:3])}\nimage_01: {_fmt(np.c_[np.eye(3), [0.5, 0, 0]])}\n"
        )
    return root


@contextmanager
def _raises(path: Path, *words: str):
    """Expect a DataError whose ``path`` is ``path`` and whose message names it and ``words``."""
    with pytest.raises(DataError) as info:
        yield info
    message = str(info.value)
    assert info.value.path == Path(path), message
    assert message.startswith(str(path)), message
    for word in words:
        assert word in message, message


# ---------------------------------------------------------------- the small builders are valid


def test_hand_made_layouts_read(tmp_path):
    """Baseline for the tests below: the unbroken layouts read without error."""
    _odometry(tmp_path / "odo")
    _object(tmp_path / "obj")
    _raw(tmp_path / "raw")
    _kitti360(tmp_path / "k360")
    frames = [
        KittiOdometry(tmp_path / "odo", "00")[0],
        KittiObject(tmp_path / "obj")[0],
        KittiRaw(tmp_path / "raw", "2011_09_26", 1)[0],
        Kitti360(tmp_path / "k360", "0000")[0],
        Kitti360(tmp_path / "k360", "0000", camera="image_01")[0],
    ]
    for frame in frames:
        assert frame.points.shape == (2, 4) and frame.image.shape == (H, W, 3)


# ---------------------------------------------------------------- missing root, folder, file


def test_missing_root(tmp_path):
    for make in (
        lambda p: KittiOdometry(p, "00"),
        lambda p: KittiObject(p),
        lambda p: KittiRaw(p, "2011_09_26", "0001"),
        lambda p: Kitti360(p, "0000"),
    ):
        with _raises(tmp_path / "nowhere", "does not exist"):
            make(tmp_path / "nowhere")


def test_root_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    with _raises(tmp_path / "file", "not a folder"):
        KittiObject(tmp_path / "file")


def test_missing_sequence_and_folders(tmp_path):
    seq = _odometry(tmp_path)
    with _raises(tmp_path / "sequences" / "05", "does not exist"):
        KittiOdometry(tmp_path, ["00", "05"])
    with _raises(seq / "image_3", "does not exist"):
        KittiOdometry(tmp_path, "00", camera="image_3")
    shutil.rmtree(seq / "velodyne")
    with _raises(seq / "velodyne", "does not exist"):
        KittiOdometry(tmp_path, "00")


def test_missing_calibration_files(tmp_path):
    seq = _odometry(tmp_path / "odo")
    (seq / "calib.txt").unlink()
    with _raises(seq / "calib.txt", "does not exist"):
        KittiOdometry(tmp_path / "odo", "00")

    split = _object(tmp_path / "obj")
    (split / "calib" / "000000.txt").unlink()
    reader = KittiObject(tmp_path / "obj")  # per-frame calibration is read with the frame
    with _raises(split / "calib" / "000000.txt", "does not exist"):
        reader[0]

    date = _raw(tmp_path / "raw")
    (date / "calib_velo_to_cam.txt").unlink()
    with _raises(date / "calib_velo_to_cam.txt", "does not exist"):
        KittiRaw(tmp_path / "raw", "2011_09_26", "0001")

    root = _kitti360(tmp_path / "k360")
    (root / "calibration" / "calib_cam_to_velo.txt").unlink()
    with _raises(root / "calibration" / "calib_cam_to_velo.txt", "does not exist"):
        Kitti360(root, "0000")


def test_missing_raw_drive(tmp_path):
    date = _raw(tmp_path)
    with _raises(date / "2011_09_26_drive_0002_sync", "does not exist"):
        KittiRaw(tmp_path, "2011_09_26", 2)


def test_kitti360_image_01_needs_cam_to_pose(tmp_path):
    root = _kitti360(tmp_path, with_pose=False)
    Kitti360(root, "0000", camera="image_00")[0]  # image_00 does not need it
    with _raises(root / "calibration" / "calib_cam_to_pose.txt", "image_01", "does not exist"):
        Kitti360(root, "0000", camera="image_01")


def test_missing_scan_file_at_read_time(tmp_path):
    seq = _odometry(tmp_path)
    reader = KittiOdometry(tmp_path, "00")
    (seq / "velodyne" / "000000.bin").unlink()
    with _raises(seq / "velodyne" / "000000.bin", "does not exist"):
        reader[0]


def test_no_frames(tmp_path):
    seq = _odometry(tmp_path, stems=())
    (seq / "velodyne").mkdir()
    (seq / "image_2").mkdir()
    with _raises(tmp_path / "sequences", "no frame"):
        KittiOdometry(tmp_path, "00")


# ---------------------------------------------------------------- malformed scans and images


def test_bin_size_not_a_multiple_of_16(tmp_path):
    seq = _odometry(tmp_path)
    path = seq / "velodyne" / "000000.bin"
    path.write_bytes(np.zeros(9, np.float32).tobytes())  # 36 bytes
    with _raises(path, "36 bytes", "multiple of 16"):
        read_velodyne_bin(path)
    with _raises(path, "multiple of 16"):
        KittiOdometry(tmp_path, "00")[0]


def test_non_finite_points_are_dropped_and_counted(tmp_path):
    seq = _odometry(tmp_path)
    path = seq / "velodyne" / "000000.bin"
    _bin(path, [[5, 0, 0, 0.1], [np.nan, 0, 0, 0.2], [6, np.inf, 0, 0.3], [7, 0, 0, np.nan], [8, 0, 0, 0.4]])
    with pytest.warns(UserWarning, match=r"dropped 3 of 5 points") as record:
        frame = KittiOdometry(tmp_path, "00")[0]
    assert str(path) in str(record[0].message)
    np.testing.assert_array_equal(frame.points[:, 0], [5, 8])


def test_image_that_does_not_decode(tmp_path):
    seq = _odometry(tmp_path)
    path = seq / "image_2" / "000000.png"
    path.write_bytes(b"this is not a png")
    with _raises(path, "decoded"):
        read_image_rgb(path)
    with _raises(path, "decoded"):
        KittiOdometry(tmp_path, "00")[0]


# ---------------------------------------------------------------- malformed calibration


def test_calibration_missing_key(tmp_path):
    seq = _odometry(tmp_path, calib=f"P2: {_fmt(_P())}\n")
    with _raises(seq / "calib.txt", "missing calibration key 'Tr'"):
        KittiOdometry(tmp_path, "00")
    with _raises(seq / "calib.txt", "'P3'"):
        KittiOdometry(tmp_path, "00", camera="image_3")


def test_calibration_wrong_number_of_values(tmp_path):
    seq = _odometry(tmp_path, calib=f"P2: {_fmt(_P())}\nTr: {_fmt(LIDAR_TO_CAM[:, :3])}\n")
    with _raises(seq / "calib.txt", "'Tr'", "9 values, expected 12"):
        KittiOdometry(tmp_path, "00")

    split = _object(tmp_path / "obj")
    path = split / "calib" / "000000.txt"
    path.write_text(path.read_text().replace("R0_rect: 1.", "R0_rect: 1. 2. 3. 1."))
    with _raises(path, "'R0_rect'", "12 values, expected 9"):
        KittiObject(tmp_path / "obj")[0]

    root = _kitti360(tmp_path / "k360")
    (root / "calibration" / "calib_cam_to_velo.txt").write_text(_fmt(np.eye(3)))
    with _raises(root / "calibration" / "calib_cam_to_velo.txt", "9 values, expected 12"):
        Kitti360(root, "0000")


def test_calibration_not_numbers_or_not_key_value(tmp_path):
    seq = _odometry(tmp_path, calib=f"P2: {_fmt(_P())}\nTr: 1 2 three\n")
    with _raises(seq / "calib.txt", "'Tr'", "not a number"):
        KittiOdometry(tmp_path, "00")
    (seq / "calib.txt").write_text("P2 with no colon\n")
    with _raises(seq / "calib.txt", "line 1"):
        read_calib_text(seq / "calib.txt")


# ---------------------------------------------------------------- image vs calibration


def test_raw_image_size_differs_from_s_rect(tmp_path):
    date = _raw(tmp_path, s_rect=(1242, 375))
    reader = KittiRaw(tmp_path, "2011_09_26", "0001")
    image = date / "2011_09_26_drive_0001_sync" / "image_02" / "data" / "0000000000.png"
    with _raises(image, "40x30", "S_rect_02", "1242x375", "different cameras"):
        reader[0]


def test_kitti360_image_size_differs_from_s_rect(tmp_path):
    root = _kitti360(tmp_path, s_rect=(1408, 376))
    image = root / "data_2d_raw" / "2013_05_28_drive_0000_sync" / "image_00" / "data_rect" / "0000000000.png"
    with _raises(image, "S_rect_00", "1408x376"):
        Kitti360(root, "0000")[0]


def test_object_principal_point_outside_image(tmp_path):
    """Object/odometry calibrations hold no image size: (cx, cy) = (20, 15) must lie inside."""
    split = _object(tmp_path, image_size=(10, 12))  # a 12x10 image, cy = 15 is below it
    with _raises(split / "image_2" / "000000.png", "principal point", "different cameras"):
        KittiObject(tmp_path)[0]


@pytest.mark.real_data
def test_real_calibration_with_the_wrong_image(data_root, tmp_path):
    """A real KITTI-360 calibration next to a KITTI-sized image is rejected."""
    root = tmp_path / "k360"
    _kitti360(root)
    shutil.copy(
        data_root / "kitti360" / "calibration" / "perspective.txt", root / "calibration" / "perspective.txt"
    )
    image = _png(
        root / "data_2d_raw" / "2013_05_28_drive_0000_sync" / "image_00" / "data_rect" / "0000000000.png",
        375,
        1242,
    )
    with _raises(image, "1242x375", "1408x376"):
        Kitti360(root, "0000")[0]


# ---------------------------------------------------------------- pairing and policies


def test_unmatched_stems_are_skipped_with_one_warning(tmp_path):
    seq = _odometry(tmp_path, stems=("000000", "000001"))
    _bin(seq / "velodyne" / "000002.bin")
    _png(seq / "image_2" / "000003.png")
    _png(seq / "image_2" / "000004.png")
    with pytest.warns(UserWarning, match=r"skipped 3 unmatched") as record:
        reader = KittiOdometry(tmp_path, "00")
    assert len(record) == 1
    message = str(record[0].message)
    assert "1 scan(s) without an image (000002)" in message
    assert "2 image(s) without a scan (000003, 000004)" in message
    assert reader.frame_ids == ["00/000000", "00/000001"]


def test_frame_with_no_point_in_the_image_is_returned(tmp_path):
    """Policy: readers return such frames; the dataset layer decides what to do with them."""
    seq = _odometry(tmp_path)
    _bin(seq / "velodyne" / "000000.bin", [[-5.0, 0, 0, 0.1], [-9.0, 1, 0, 0.2]])  # behind
    frame = KittiOdometry(tmp_path, "00")[0]
    assert frame.points.shape == (2, 4)
    z = (frame.T_cam_lidar[:3, :3] @ frame.points[:, :3].T.astype(float) + frame.T_cam_lidar[:3, 3:])[2]
    assert (z < 0).all()


def test_bad_arguments_are_value_errors(tmp_path):
    _odometry(tmp_path)
    with pytest.raises(ValueError, match="camera"):
        KittiOdometry(tmp_path, "00", camera="image_02")
    with pytest.raises(ValueError, match="sequences"):
        KittiOdometry(tmp_path, [])
    with pytest.raises(ValueError, match="velodyne"):
        KittiObject(tmp_path, velodyne="lidar")
    with pytest.raises(ValueError, match="camera"):
        Kitti360(tmp_path, "0000", camera="image_02")
    reader = KittiOdometry(tmp_path, "00")
    with pytest.raises(IndexError):
        reader[1]
    with pytest.raises(TypeError):
        reader["0"]
