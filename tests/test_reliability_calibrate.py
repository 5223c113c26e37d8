"""``dxq calibrate``: ``--out`` complete or untouched, bad arguments in one line, rotations well conditioned.

The checkpoint is the untrained small model of ``test_calibration_cli``: these tests check what
is written and when, not accuracy.
"""

from __future__ import annotations

import csv
import errno

import numpy as np
import pytest
import torch
import yaml
from scipy.spatial.transform import Rotation
from test_calibration_cli import T_TRUE, checkpoint, write_rig  # noqa: F401 -- checkpoint is a fixture

import dxq_lightning.calibration.methods as methods_module
import dxq_lightning.calibration.output_folder as output_folder_module
import dxq_lightning.calibration.pipeline as calibrate_module
from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration import read_extrinsic, translation_and_rpy
from dxq_lightning.calibration.extrinsic_io import correction_fields, rotation_fields
from dxq_lightning.geometry import perturbation_from_parameters

OUTPUTS = {"extrinsic.yaml", "extrinsic_kitti.txt", "frames.csv", "report.html", "figures"}


def _argv(checkpoint, rig, out, *extra):
    return ["--ckpt", str(checkpoint), "--data", str(rig), "--out", str(out), "--image-size", "64", "256",
            "--min-points", "200", "--overlays", "1", "--no-progress", "--threads", "1",
            "--image-check-frames", "0", "--start-check", "off", *extra]  # fmt: skip


def _one_line(err: str) -> str:
    """The one ``dxq calibrate`` line of stderr, which must also be its last line."""
    lines = [line for line in err.splitlines() if line.strip()]
    ours = [line for line in lines if line.startswith("dxq calibrate")]
    assert len(ours) == 1 and ours[0] == lines[-1], err
    return ours[0]


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture()
def rig(tmp_path):
    return write_rig(tmp_path / "rig", n=3)


# -- item 3: --out ---------------------------------------------------------------------------
def test_a_non_empty_out_is_refused_without_overwrite(checkpoint, rig, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "old_overlay.png").write_bytes(b"old")
    assert calibrate_main(_argv(checkpoint, rig, out)) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(out) in line and "--overwrite" in line
    assert sorted(p.name for p in out.rglob("*")) == ["figures", "old_overlay.png"]  # untouched

    assert calibrate_main(_argv(checkpoint, rig, out, "--overwrite")) == 0
    assert {p.name for p in out.iterdir()} == OUTPUTS
    assert not (out / "figures" / "old_overlay.png").exists()  # the earlier run's figures are gone
    assert _leftovers(tmp_path) == []


def test_an_unwritable_out_fails_before_any_work(checkpoint, rig, tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    loaded = []
    monkeypatch.setattr(methods_module, "load_model", lambda *a: loaded.append(a))
    assert calibrate_main(_argv(checkpoint, rig, blocker / "out")) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(blocker / "out") in line and "cannot write there" in line
    assert loaded == []  # refused before the checkpoint was even read

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(output_folder_module.tempfile, "mkdtemp", denied)
    assert calibrate_main(_argv(checkpoint, rig, tmp_path / "out")) == 2
    assert "Permission denied" in _one_line(capsys.readouterr().err) and loaded == []


@pytest.mark.parametrize(
    "failure", [KeyboardInterrupt(), OSError(errno.ENOSPC, "No space left on device", "report.html")]
)
def test_an_interrupt_or_write_error_leaves_out_as_it_was(checkpoint, rig, tmp_path, capsys, monkeypatch, failure):
    out = tmp_path / "out"
    assert calibrate_main(_argv(checkpoint, rig, out)) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()

    def fail(*args, **kwargs):  # while the report renders, after extrinsic.yaml was written
        raise failure

    monkeypatch.setattr(calibrate_module, "write_report", fail)
    code = calibrate_main(_argv(checkpoint, rig, out, "--overwrite", "--perturb", "0.05", "0", "0", "0", "1", "0"))
    line = _one_line(capsys.readouterr().err)
    assert code == (130 if isinstance(failure, KeyboardInterrupt) else 2)
    assert "left as it was" in line
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert _leftovers(tmp_path) == []  # the staging folder is gone too

    assert calibrate_main(_argv(checkpoint, rig, tmp_path / "fresh")) != 0
    assert not (tmp_path / "fresh").exists()  # a first run interrupted leaves nothing at all
    capsys.readouterr()


# -- item 7: bad arguments -------------------------------------------------------------------
@pytest.mark.parametrize("value", ["nan", "inf"])
def test_a_non_finite_perturbation_is_a_bad_argument(checkpoint, rig, tmp_path, capsys, value):
    code = calibrate_main(_argv(checkpoint, rig, tmp_path / "out", "--perturb", "0", "0", "0", value, "0", "0"))
    line = _one_line(capsys.readouterr().err)
    assert code == 2 and "--perturb" in line and "finite" in line and not (tmp_path / "out").exists()


@pytest.mark.parametrize("option", ["--initial", "--ground-truth"])
def test_a_binary_extrinsic_file_is_one_line(checkpoint, rig, tmp_path, capsys, option):
    binary = tmp_path / "photo.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    code = calibrate_main(_argv(checkpoint, rig, tmp_path / "out", option, str(binary)))
    line = _one_line(capsys.readouterr().err)
    assert code == 2 and str(binary) in line and "UTF-8" in line


# -- item 8: rotations -----------------------------------------------------------------------
def _euler_deg(R):
    """Roll, pitch, yaw of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (SciPy's intrinsic ZYX)."""
    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)
    return np.array([roll, pitch, yaw])


def test_the_correction_at_kittis_pitch_minus_90_is_the_small_rotation():
    """KITTI's rig has pitch -90 deg, where roll and yaw are degenerate: a 0.36 deg change of the
    extrinsic must read as 0.36 deg, not as tens of degrees of roll and yaw."""
    assert translation_and_rpy(T_TRUE)[1][1] == pytest.approx(-90.0)
    params = np.array([0.01, -0.02, 0.005, 0.2, -0.25, 0.15])  # m, deg
    dT = perturbation_from_parameters(torch.tensor(params[None]))[0].numpy()
    T_start = T_TRUE @ np.linalg.inv(dT)  # how --perturb makes a start
    c = correction_fields(T_start, T_TRUE)
    np.testing.assert_allclose(c["translation_m"], params[:3], atol=1e-12)
    np.testing.assert_allclose(c["rotation_rpy_deg"], params[3:], atol=1e-9)
    angle = np.degrees(Rotation.from_matrix(dT[:3, :3]).magnitude())
    assert c["angle_deg"] == pytest.approx(angle, rel=1e-9) and angle == pytest.approx(0.36, abs=0.01)
    # the absolute Euler angles of the two do not tell the same story (gimbal lock)
    rpy_start, rpy_end = translation_and_rpy(T_start)[1], translation_and_rpy(T_TRUE)[1]
    assert max(abs(a - b) for a, b in zip(rpy_start, rpy_end)) > 5 * angle

    fields = rotation_fields(T_TRUE)
    w, x, y, z = fields["rotation_quaternion_wxyz"]
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), T_TRUE[:3, :3], atol=1e-12)
    assert w >= 0
    np.testing.assert_allclose(
        Rotation.from_rotvec(np.radians(fields["rotation_vector_deg"])).as_matrix(), T_TRUE[:3, :3], atol=1e-12
    )


def test_outputs_report_the_correction_and_read_back(checkpoint, rig, tmp_path, capsys):
    out = tmp_path / "out"
    assert calibrate_main(_argv(checkpoint, rig, out, "--perturb", "0.03", "-0.02", "0.01", "0.4", "-0.3", "0.2")) == 0
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    T, T0 = np.array(doc["T_cam_lidar"]), np.array(doc["initial"]["T_cam_lidar"])
    dT = np.linalg.inv(T0) @ T
    c = doc["correction_from_initial"]
    np.testing.assert_allclose(c["translation_m"], dT[:3, 3], atol=1e-12)
    np.testing.assert_allclose(c["rotation_rpy_deg"], _euler_deg(dT[:3, :3]), atol=1e-9)
    w, x, y, z = doc["rotation_quaternion_wxyz"]
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), T[:3, :3], atol=1e-12)

    with (out / "frames.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["T_00"]]
    assert rows
    for r in rows:  # the correction columns from the matrix columns and the start pose
        T_row = np.vstack([np.array([float(r[f"T_{i}{j}"]) for i in range(3) for j in range(4)]).reshape(3, 4),
                           [0, 0, 0, 1]])  # fmt: skip
        q = [float(r[k]) for k in ("start_qx", "start_qy", "start_qz", "start_qw")]
        T_start = np.eye(4)
        T_start[:3, :3] = Rotation.from_quat(q).as_matrix()
        T_start[:3, 3] = [float(r[k]) for k in ("start_tx_m", "start_ty_m", "start_tz_m")]
        d = np.linalg.inv(T_start) @ T_row
        got = [float(r[k]) for k in ("corr_roll_deg", "corr_pitch_deg", "corr_yaw_deg")]
        np.testing.assert_allclose(got, _euler_deg(d[:3, :3]), atol=1e-7)
        np.testing.assert_allclose([float(r[k]) for k in ("corr_tx_m", "corr_ty_m", "corr_tz_m")], d[:3, 3], atol=1e-9)

    # extrinsic.yaml still starts another run, exactly
    np.testing.assert_array_equal(read_extrinsic(out / "extrinsic.yaml"), T)
    again = tmp_path / "again"
    assert calibrate_main(_argv(checkpoint, rig, again, "--initial", str(out / "extrinsic.yaml"))) == 0
    second = yaml.safe_load((again / "extrinsic.yaml").read_text())
    np.testing.assert_array_equal(np.array(second["initial"]["T_cam_lidar"]), T)
    assert "correction" in capsys.readouterr().out
