"""``dxq calibrate`` on bad input: exit code 2 and one line naming the file or option (not a
checkpoint, mismatched or unknown files, a bad calib.yaml, an image size the model cannot take,
bad counts and devices, no usable frame).

The checkpoint is the untrained small model of ``test_calibration_cli``.
"""

import torch
import yaml
from test_calibration_cli import base_argv, checkpoint, run_bad, write_rig  # noqa: F401 -- checkpoint is a fixture

from dxq_lightning.cli import main as dxq_main
from dxq_lightning.cli.calibrate import calibrate_main


def test_not_a_checkpoint(tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=1)
    fake = tmp_path / "model.ckpt"
    torch.save({"state_dict": {"encoder.weight": torch.zeros(1)}}, fake)
    line = run_bad(["calibrate", *base_argv(fake, rig, tmp_path / "out")], capsys, entry=dxq_main)
    assert str(fake) in line and "not a DXQ-Net checkpoint" in line
    text = tmp_path / "notes.ckpt"
    text.write_text("hello")
    assert str(text) in run_bad(base_argv(text, rig, tmp_path / "out"), capsys)


def test_mismatched_folder(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=3)
    (rig / "points" / "000001.bin").unlink()
    line = run_bad(base_argv(checkpoint, rig, tmp_path / "out"), capsys)
    assert str(rig) in line and "3 images and 2 point clouds" in line and "000001" in line


def test_unknown_point_format(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=2)
    (rig / "points" / "000001.bin").rename(rig / "points" / "000001.las")
    line = run_bad(base_argv(checkpoint, rig, tmp_path / "out"), capsys)
    assert str(rig / "points" / "000001.las") in line and "unsupported point cloud format" in line


def test_calib_yaml_missing_a_key(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=2)
    calib = yaml.safe_load((rig / "calib.yaml").read_text())
    del calib["K"]
    (rig / "calib.yaml").write_text(yaml.safe_dump(calib))
    line = run_bad(base_argv(checkpoint, rig, tmp_path / "out"), capsys)
    assert str(rig / "calib.yaml") in line and "missing key 'K'" in line


def test_image_size_the_model_cannot_take(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=2)
    argv = base_argv(checkpoint, rig, tmp_path / "out")
    argv[argv.index("--image-size") + 1 : argv.index("--image-size") + 3] = ["100", "300"]
    line = run_bad(argv, capsys)
    assert "--image_size 100 300" in line and "multiples of 8" in line
    argv[argv.index("--image-size") + 1 : argv.index("--image-size") + 3] = ["32", "256"]
    assert "at least 64" in run_bad(argv, capsys)


def test_missing_initial_and_unknown_layout(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=2)
    missing = tmp_path / "nope.yaml"
    assert str(missing) in run_bad(
        base_argv(checkpoint, rig, tmp_path / "out", "--initial", str(missing)), capsys
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    line = run_bad(base_argv(checkpoint, empty, tmp_path / "out"), capsys)
    assert str(empty) in line and "--kind" in line


def test_bad_counts_and_devices(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=1)
    assert "--iterations 0: must be >= 1" in run_bad(
        base_argv(checkpoint, rig, tmp_path / "out", "--iterations", "0"), capsys
    )
    if not torch.cuda.is_available():
        assert "--device cuda" in run_bad(
            base_argv(checkpoint, rig, tmp_path / "out", "--device", "cuda"), capsys
        )
    assert calibrate_main(["--help"]) == 0
    assert "--perturb" in capsys.readouterr().out


def test_every_frame_unusable_is_an_error(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=2, behind=(0, 1))
    line = run_bad(base_argv(checkpoint, rig, tmp_path / "out"), capsys)
    assert "no frame could be calibrated" in line and "000000.bin" in line

