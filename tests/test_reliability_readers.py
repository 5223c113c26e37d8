"""Every KITTI / KITTI-360 reader turns a broken calibration into a DataError naming the file.

A singular ``P``, a binary (non-UTF-8) calibration file and a scaled
(non-rigid) extrinsic are refused by every reader with the file in the message; training skips
such a frame with a warning; a 0-byte scan is announced.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from test_data_errors import LIDAR_TO_CAM, _bin, _fmt, _kitti360, _object, _odometry, _P, _png, _raises, _raw

from dxq_lightning.calibration import read_extrinsic
from dxq_lightning.data.dataset import CalibrationDataset
from dxq_lightning.data.io import as_rigid_transform, read_velodyne_bin, split_projection
from dxq_lightning.data.kitti import KittiObject, KittiOdometry, KittiRaw
from dxq_lightning.data.kitti360 import Kitti360

SINGULAR_P = np.zeros((3, 4))
SCALED = np.c_[1.02 * LIDAR_TO_CAM[:, :3], LIDAR_TO_CAM[:, 3]]  # 2 % scale: not a rotation
BINARY = b"P2: \xff\xfe\x00\x9c binary junk\n"


def _object_calib(P=None, Tr=LIDAR_TO_CAM) -> str:
    return f"P2: {_fmt(_P() if P is None else P)}\nR0_rect: {_fmt(np.eye(3))}\nTr_velo_to_cam: {_fmt(Tr)}\n"


def test_split_projection_refuses_a_singular_matrix(tmp_path):
    with _raises(tmp_path / "calib.txt", "'P2'", "camera matrix"):
        split_projection(SINGULAR_P, tmp_path / "calib.txt", "P2")
    K, offset = split_projection(_P((-0.5, 0, 0)))  # a valid one still splits: K [I | t]
    np.testing.assert_allclose(K @ np.c_[np.eye(3), offset[:3, 3]], _P((-0.5, 0, 0)), atol=1e-12)


@pytest.mark.parametrize("problem", ["singular", "binary", "scaled"])
def test_odometry(tmp_path, problem):
    calib = {
        "singular": f"P2: {_fmt(SINGULAR_P)}\nTr: {_fmt(LIDAR_TO_CAM)}\n",
        "scaled": f"P2: {_fmt(_P())}\nTr: {_fmt(SCALED)}\n",
        "binary": "placeholder",
    }[problem]
    seq = _odometry(tmp_path, calib)
    if problem == "binary":
        (seq / "calib.txt").write_bytes(BINARY)
    with _raises(seq / "calib.txt", {"singular": "'P2'", "scaled": "not a rotation", "binary": "UTF-8"}[problem]):
        KittiOdometry(tmp_path, "00")


@pytest.mark.parametrize("problem", ["singular", "binary", "scaled"])
def test_object_frame(tmp_path, problem):
    split = _object(tmp_path)
    calib = split / "calib" / "000000.txt"
    if problem == "binary":
        calib.write_bytes(BINARY)
    else:
        calib.write_text(_object_calib(P=SINGULAR_P) if problem == "singular" else _object_calib(Tr=SCALED))
    source = KittiObject(tmp_path)  # per-frame calibration: read with the frame
    with _raises(calib, {"singular": "'P2'", "scaled": "Tr_velo_to_cam", "binary": "UTF-8"}[problem]):
        source[0]


def _break(problem, projection_file, key, extrinsic_file, scaled_text):
    """Spoil one sequence-wide calibration file; returns ``(the file, a word of the message)``."""
    if problem == "singular":
        text = projection_file.read_text()
        projection_file.write_text(text.replace(f"{key}: {_fmt(_P())}", f"{key}: {_fmt(SINGULAR_P)}"))
        return projection_file, f"'{key}'"
    if problem == "binary":
        extrinsic_file.write_bytes(BINARY)
        return extrinsic_file, "UTF-8"
    extrinsic_file.write_text(scaled_text)
    return extrinsic_file, "not a rotation"


@pytest.mark.parametrize("problem", ["singular", "binary", "scaled"])
def test_raw(tmp_path, problem):
    date = _raw(tmp_path)
    scaled = f"R: {_fmt(SCALED[:, :3])}\nT: {_fmt(SCALED[:, 3])}\n"
    bad, word = _break(problem, date / "calib_cam_to_cam.txt", "P_rect_02", date / "calib_velo_to_cam.txt", scaled)
    with _raises(bad, word):
        KittiRaw(tmp_path, "2011_09_26", "0001")


@pytest.mark.parametrize("problem", ["singular", "binary", "scaled"])
def test_kitti360(tmp_path, problem):
    calib = _kitti360(tmp_path) / "calibration"
    scaled = _fmt(np.c_[0.5 * np.eye(3), np.zeros(3)]) + "\n"
    bad, word = _break(problem, calib / "perspective.txt", "P_rect_00", calib / "calib_cam_to_velo.txt", scaled)
    with _raises(bad, word):
        Kitti360(tmp_path, "0000")


def test_rigidity_check_is_the_rig_folders(tmp_path):
    """The readers keep the published values; the rig folder snaps 7-digit rounding to a rotation."""
    rounded = np.round(LIDAR_TO_CAM + [[0, 0, 0, 0], [0, 0, 0, 0], [1e-7, 0, 0, 0]], 7)
    kept = as_rigid_transform(rounded, tmp_path / "x", snap=False)
    snapped = as_rigid_transform(rounded, tmp_path / "x")
    np.testing.assert_array_equal(kept[:3], rounded)
    R = snapped[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    with _raises(tmp_path / "x", "not a rotation"):
        as_rigid_transform(SCALED, tmp_path / "x", snap=False)


def test_training_skips_a_broken_frame_with_a_warning(tmp_path, caplog):
    split = _object(tmp_path)
    for stem in ("000001", "000002"):  # two more frames; the middle one has a singular P2
        _bin(split / "velodyne" / f"{stem}.bin", [[5.0, 0.0, 0.0, 0.3]] * 4)
        _png(split / "image_2" / f"{stem}.png")
    (split / "calib" / "000001.txt").write_text(_object_calib(P=SINGULAR_P))
    (split / "calib" / "000002.txt").write_text(_object_calib())
    dataset = CalibrationDataset(KittiObject(tmp_path), image_size=(32, 40), split="train", min_points=1)
    with caplog.at_level(logging.WARNING, logger="dxq_lightning.data.dataset"):
        sample = dataset[1]
    assert sample is not None
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "skipping unreadable training frame 1" in warned and "000001.txt" in warned
    test_set = CalibrationDataset(KittiObject(tmp_path), image_size=(32, 40), split="test", min_points=1)
    with _raises(split / "calib" / "000001.txt", "'P2'"):
        test_set[1]  # a test set must be what it claims: no silent skip


def test_an_empty_scan_is_announced(tmp_path):
    path = tmp_path / "empty.bin"
    path.write_bytes(b"")
    with pytest.warns(UserWarning, match="empty scan"):
        points = read_velodyne_bin(path)
    assert points.shape == (0, 4)


def test_a_binary_extrinsic_file_names_the_file(tmp_path):
    for name in ("start.yaml", "start.txt"):
        path = tmp_path / name
        path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff")
        with _raises(path, "UTF-8"):
            read_extrinsic(path)
