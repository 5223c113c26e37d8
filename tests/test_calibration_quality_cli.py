"""The verdict through ``dxq calibrate``: ``--max-correction`` refuses frames, a failed run exits 3 and its
``extrinsic.yaml`` cannot be taken for a calibration; the ``quality`` block's keys and their round trip."""

import numpy as np
import pytest
import yaml
from test_calibration_cli import NO_CHECKS, T_TRUE, checkpoint, read_rows, write_rig  # noqa: F401 -- a fixture

from dxq_lightning.calibration import read_extrinsic, write_extrinsic_yaml
from dxq_lightning.cli.calibrate import EXIT_FAILED, calibrate_main
from dxq_lightning.calibration.quality import AXIS_KEYS, assess_quality
from dxq_lightning.data.errors import DataError
from test_calibration_quality import clean


def argv(checkpoint, rig, out, *extra):
    return ["--ckpt", str(checkpoint), "--data", str(rig), "--out", str(out), "--image-size", "64", "256",
            "--min-points", "200", "--overlays", "0", "--no-progress", "--threads", "1", *NO_CHECKS, *extra]  # fmt: skip


def test_a_start_range_too_small_for_the_correction_fails_the_run_with_exit_code_3(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=3)
    out = tmp_path / "out"
    # The untrained model moves the extrinsic by tenths of a degree: more than a declared 0.01 deg.
    assert calibrate_main(argv(checkpoint, rig, out, "--max-correction", "0.001", "0.01")) == EXIT_FAILED == 3
    printed = capsys.readouterr()
    assert "quality: FAILED" in printed.out and "Tr: " not in printed.out and "FAILED its quality check" in printed.err
    rows = read_rows(out / "frames.csv")
    assert [r["status"] for r in rows] == ["failed"] * 3
    assert all("exceeds --max_correction 0.001 m / 0.01 deg; frame refused" in r["message"] for r in rows)
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    codes = [r["code"] for r in doc["quality"]["reasons"]]
    assert doc["quality"]["verdict"] == "failed" and {"correction_beyond_bound", "most_frames_unusable"} <= set(codes)
    assert "T_cam_lidar" not in doc and np.array(doc["rejected"]["T_cam_lidar"]).shape == (4, 4)
    assert not (out / "extrinsic_kitti.txt").exists() and (out / "report.html").is_file()
    with pytest.raises(DataError, match="failed its quality check"):
        read_extrinsic(out / "extrinsic.yaml")
    # the same frames with the default range: nothing refused, the result written as a calibration
    assert calibrate_main(argv(checkpoint, rig, tmp_path / "ok")) == 0
    assert "failed" not in [r["status"] for r in read_rows(tmp_path / "ok" / "frames.csv")]
    doc = yaml.safe_load((tmp_path / "ok" / "extrinsic.yaml").read_text())
    assert doc["quality"]["verdict"] == "uncertain"  # the checks were off
    assert {"image_check_not_run", "start_check_not_run"} <= {r["code"] for r in doc["quality"]["reasons"]}
    np.testing.assert_array_equal(read_extrinsic(tmp_path / "ok" / "extrinsic.yaml"), np.array(doc["T_cam_lidar"]))


@pytest.mark.parametrize("values, words", [(["15", "7.5"], "metres, not centimetres"), (["0", "5"], "two positive")])
def test_bad_max_correction_is_one_line_naming_the_option(checkpoint, tmp_path, capsys, values, words):
    rig = write_rig(tmp_path / "rig", n=1)
    assert calibrate_main(argv(checkpoint, rig, tmp_path / "out", "--max-correction", *values)) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("dxq calibrate: error: ")]
    assert len(lines) == 1 and "--max_correction" in lines[0] and words in lines[0] and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_the_quality_block_has_exactly_its_keys_and_reads_back(tmp_path):
    quality = assess_quality(clean()).as_dict()
    path = write_extrinsic_yaml(tmp_path / "e.yaml", T_TRUE, {"note": "x"}, T_initial=T_TRUE, quality=quality)
    doc = yaml.safe_load(path.read_text())
    assert list(doc)[:2] == ["quality", "T_cam_lidar"]
    assert set(doc["quality"]) == {"verdict", "reasons", "uncertainty_95"} and doc["quality"]["verdict"] == "ok"
    assert list(doc["quality"]["uncertainty_95"]) == list(AXIS_KEYS)
    assert all(isinstance(v, float) and v >= 0 for v in doc["quality"]["uncertainty_95"].values())
    np.testing.assert_array_equal(read_extrinsic(path), T_TRUE)  # --initial ignores the block
    uncertain = assess_quality(clean(start_shift=None)).as_dict()
    doc = yaml.safe_load(write_extrinsic_yaml(tmp_path / "u.yaml", T_TRUE, quality=uncertain).read_text())
    assert doc["quality"]["reasons"] == [{"code": "start_check_not_run", "message": uncertain["reasons"][0]["message"]}]
    np.testing.assert_array_equal(read_extrinsic(tmp_path / "u.yaml"), T_TRUE)
