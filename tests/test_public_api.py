"""The public API: ``from dxq_lightning import calibrate, DXQCalibrator ...``, light to import.

``calibrate`` is the Python twin of ``dxq calibrate``: on a real KITTI raw frame with the shipped
model it returns the extrinsic, the verdict and the 95 % half-widths, the same as the command
line writes to ``extrinsic.yaml`` for the same options.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import dxq_lightning

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "dxq_small_anyrig.ckpt"
PERTURB = [0.05, -0.03, 0.02, 1.0, -1.5, 2.0]
FAST = {"frames": 1, "image_size": (128, 416), "start_check": False, "image_check_frames": 0, "overlays": 0}
"""One frame at a small size, the second start and the image-swap check off: seconds, not minutes."""


def test_importing_the_package_loads_no_torch():
    code = "import sys, dxq_lightning; print('torch' in sys.modules, 'lightning' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]


def test_every_export_resolves():
    from dxq_lightning import DXQCalibrator, calibrate  # noqa: F401 -- the import under test

    for name in dxq_lightning.__all__:
        assert getattr(dxq_lightning, name) is not None
    assert set(dxq_lightning.__all__) <= set(dir(dxq_lightning))
    with pytest.raises(AttributeError, match="no_such_name"):
        dxq_lightning.no_such_name  # noqa: B018


@pytest.mark.real_data
def test_load_frames_reads_a_real_drive(data_root):
    frames = dxq_lightning.load_frames(data_root / "kitti_raw")
    frame = frames[0]
    assert isinstance(frame, dxq_lightning.Frame) and frame.image.dtype == np.uint8
    assert frame.points.shape[1] == 4 and frame.K.shape == (3, 3) and frame.T_cam_lidar.shape == (4, 4)
    with pytest.raises(dxq_lightning.DataError, match="no_such_folder"):
        dxq_lightning.load_frames(data_root / "no_such_folder")


@pytest.mark.real_data
def test_calibrate_one_real_frame_like_the_command_line(data_root, tmp_path, capsys):
    from dxq_lightning import CalibrationRun, calibrate
    from dxq_lightning.cli.calibrate import calibrate_main

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as --threads 1 below: float32 sums depend on the thread count
    try:
        run = calibrate(data_root / "kitti_raw", tmp_path / "api", SHIPPED, perturb=PERTURB, progress=False, **FAST)
    finally:
        torch.set_num_threads(threads)
    assert isinstance(run, CalibrationRun) and run.extrinsic.shape == (4, 4)
    # one frame is too little evidence for "ok": the verdict says so, the half-widths are the start range
    assert run.verdict == "uncertain" and run.quality["verdict"] == run.verdict
    assert run.uncertainty_95 == {"x_cm": 15.0, "y_cm": 15.0, "z_cm": 15.0,
                                             "roll_deg": 7.5, "pitch_deg": 7.5, "yaw_deg": 7.5}  # fmt: skip
    doc = yaml.safe_load((tmp_path / "api" / "extrinsic.yaml").read_text())
    np.testing.assert_allclose(run.extrinsic, np.array(doc["T_cam_lidar"]), atol=1e-12)

    argv = ["--ckpt_path", str(SHIPPED), "--data", str(data_root / "kitti_raw"), "--out", str(tmp_path / "cli"),
            "--perturb", *map(str, PERTURB), "--frames", "1", "--image_size", "128", "416", "--start_check", "off",
            "--image_check_frames", "0", "--overlays", "0", "--progress", "false", "--threads", "1"]  # fmt: skip
    assert calibrate_main(argv) == 0
    capsys.readouterr()
    cli = yaml.safe_load((tmp_path / "cli" / "extrinsic.yaml").read_text())
    np.testing.assert_allclose(np.array(cli["T_cam_lidar"]), run.extrinsic, atol=1e-12)
    assert cli["quality"]["verdict"] == run.verdict


def test_calibrate_raises_clear_errors(tmp_path):
    from dxq_lightning import CalibrateError, DataError, calibrate

    with pytest.raises(CalibrateError, match="iterations"):
        calibrate(tmp_path, tmp_path / "out", SHIPPED, iterations=0)
    with pytest.raises(TypeError, match="unknown options"):
        calibrate(tmp_path, tmp_path / "out", SHIPPED, rounds=2)
    with pytest.raises(DataError, match=str(tmp_path / "empty")):
        (tmp_path / "empty").mkdir()
        calibrate(tmp_path / "empty", tmp_path / "out", SHIPPED)
    assert not (tmp_path / "out").exists()
