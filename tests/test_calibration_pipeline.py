"""``dxq_lightning.calibration.calibrate``: the library entry point behind ``dxq calibrate``."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
import yaml
from test_calibration_cli import checkpoint, write_rig  # noqa: F401 -- checkpoint is a fixture

from dxq_lightning.calibration import CalibrateError, CalibrationRun, calibrate
from dxq_lightning.cli.calibrate import calibrate_main

SMALL = {"image_size": (64, 208), "max_points": 3000, "overlays": 0, "progress": False, "image_check_frames": 0,
         "start_check": False}  # an untrained model: the checks off, so the verdict is uncertain, not failed


@pytest.mark.real_data
def test_a_drive_folder_calibrates_like_the_root_with_date_and_drive(checkpoint, data_root, tmp_path, capsys):
    drive = data_root / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_unknown_sync"
    perturb = [0.04, 0.0, -0.02, 1.0, 0.5, -1.5]
    # one thread, as the command line's --threads 1 below: float32 sums depend on the thread count
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = calibrate(drive, tmp_path / "lib", checkpoint, frames=3, perturb=perturb, **SMALL)
    finally:
        torch.set_num_threads(threads)
    assert isinstance(run, CalibrationRun) and run.extrinsic.shape == (4, 4)
    doc = yaml.safe_load((tmp_path / "lib" / "extrinsic.yaml").read_text())
    np.testing.assert_allclose(run.extrinsic, np.array(doc["T_cam_lidar"]), atol=1e-12)
    assert {p.name for p in run.paths} >= {"extrinsic.yaml", "extrinsic_kitti.txt", "frames.csv", "report.html"}
    assert all(p.is_file() for p in run.paths)
    with (tmp_path / "lib" / "frames.csv").open() as f:
        assert [r["frame_id"] for r in csv.DictReader(f)] == [r["frame_id"] for r in run.rows]
    assert run.summary.kind == "kitti_raw" and run.summary.frames_total == 3

    # the command line with the dataset root and the date and drive spelt out: the same answer
    argv = ["--ckpt", str(checkpoint), "--data", str(data_root / "kitti_raw"), "--date", "2011_09_26",
            "--drive", "unknown", "--frames", "3", "--perturb", *map(str, perturb), "--out", str(tmp_path / "cli"),
            "--image-size", "64", "208", "--max-points", "3000", "--overlays", "0", "--no-progress",
            "--image-check-frames", "0", "--start-check", "off", "--threads", "1"]  # fmt: skip
    assert calibrate_main(argv) == 0
    capsys.readouterr()
    cli = yaml.safe_load((tmp_path / "cli" / "extrinsic.yaml").read_text())
    np.testing.assert_allclose(np.array(cli["T_cam_lidar"]), run.extrinsic, atol=1e-12)


def test_warnings_go_to_the_callback_and_bad_options_raise(checkpoint, tmp_path):
    rig = write_rig(tmp_path / "rig", n=3, behind=(1,))  # frame 1's points are behind the camera
    warnings: list[str] = []
    run = calibrate(rig, tmp_path / "out", checkpoint, min_points=200, warn=warnings.append, **SMALL)
    assert run.summary.kind == "folder" and run.summary.frames_total == 3
    assert [r["status"] for r in run.rows].count("skipped") == 1
    assert len(warnings) == 1 and "000001.bin" in warnings[0] and "skipped" in warnings[0]
    with pytest.raises(CalibrateError, match="--iterations 0: must be >= 1"):
        calibrate(rig, tmp_path / "bad", checkpoint, iterations=0)
    with pytest.raises(TypeError, match="unknown options"):
        calibrate(rig, tmp_path / "bad", checkpoint, rounds=2)
    assert not (tmp_path / "bad").exists()
