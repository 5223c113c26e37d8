"""``dxq calibrate`` end to end (KITTI raw with a known perturbation, a rig folder over two rounds,
frame selection, a frame without points in view) and flip averaging.

The checkpoint is an *untrained* ``DXQNetModule(size="small", iterations=2)`` saved in
Lightning's checkpoint format: these tests check the plumbing (frames in, the robust
aggregate, files out, clear errors), not calibration accuracy, which needs a trained model.
The checkpoint fixture, the rig folder and the bad-input helpers here are shared with the other
calibrate tests; the bad-input paths are in ``test_calibration_cli_errors.py``, the extrinsic files
in ``test_calibration_extrinsic_files.py``.
"""

import csv
import math

import cv2
import lightning
import numpy as np
import pytest
import torch
import yaml
from scipy.spatial.transform import Rotation

from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration import read_extrinsic, translation_and_rpy, write_extrinsic_yaml
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.kitti import KittiRaw
from dxq_lightning.geometry import perturbation_from_parameters
from dxq_lightning.training.module import DXQNetModule

H, W = 80, 256
K = np.array([[180.0, 0, 127.5], [0, 180.0, 39.5], [0, 0, 1]])
T_TRUE = np.array([[0, -1, 0, 0.02], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1.0]])
NO_CHECKS = ("--image-check-frames", "0", "--start-check", "off")
"""An untrained model fails the image-swap check; tests of the plumbing turn the checks off (verdict: uncertain)."""


def save_checkpoint(module, path):
    """``module`` in Lightning's checkpoint format (what ``dxq calibrate`` loads)."""
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
            "pytorch-lightning_version": lightning.__version__,
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2))
    return save_checkpoint(module, tmp_path_factory.mktemp("ckpt") / "untrained.ckpt")


def write_rig(root, n=4, behind=()):
    """A rig folder: points on surfaces 4-30 m in front of the camera, smooth random images."""
    (root / "images").mkdir(parents=True)
    (root / "points").mkdir()
    calib = {"image_width": W, "image_height": H, "K": K.tolist(), "T_cam_lidar": T_TRUE.tolist()}
    (root / "calib.yaml").write_text(yaml.safe_dump(calib))
    for i in range(n):
        rng = np.random.default_rng(i)
        m = 3000
        uv1 = np.stack([rng.uniform(0, W - 1, m), rng.uniform(0, H - 1, m), np.ones(m)], 1)
        depth = rng.uniform(4, 30, m)
        cam = (np.linalg.inv(K) @ uv1.T).T * depth[:, None]
        if i in behind:
            cam[:, 2] *= -1
        lidar = (cam - T_TRUE[:3, 3]) @ T_TRUE[:3, :3]  # inverse of x_cam = R x + t
        pts = np.concatenate([lidar, rng.uniform(0, 1, (m, 1))], 1).astype(np.float32)
        pts.tofile(root / "points" / f"{i:06d}.bin")
        image = cv2.resize(rng.integers(0, 255, (H // 8, W // 8, 3), dtype=np.uint8), (W, H))
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), image)
    return root


def read_rows(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def frame_T(row):
    T = np.eye(4)
    T[:3] = np.array([float(row[f"T_{r}{c}"]) for r in range(3) for c in range(4)]).reshape(3, 4)
    return T


def se3_log_scipy(T):
    """``[rho, omega]``, independent of the Kornia log the aggregator uses."""
    omega = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    a = np.linalg.norm(omega)
    Wx = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    V = (
        np.eye(3) + 0.5 * Wx
        if a < 1e-9
        else np.eye(3) + (1 - math.cos(a)) / a**2 * Wx + (a - math.sin(a)) / a**3 * Wx @ Wx
    )
    return np.concatenate([np.linalg.solve(V, T[:3, 3]), omega])


def check_outputs(out, n_rows, has_truth):
    """Every output exists and parses; returns (extrinsic.yaml dict, frames.csv rows).

    A failed verdict keeps the transform under ``rejected``: no ``T_cam_lidar``, no KITTI line,
    and ``--initial`` refuses the file.
    """
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert list(doc)[0] == "quality" and doc["quality"]["verdict"] in ("ok", "uncertain", "failed")
    failed = doc["quality"]["verdict"] == "failed"
    pose = doc["rejected"] if failed else doc
    assert ("T_cam_lidar" in doc) != failed
    T = np.array(pose["T_cam_lidar"])
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0) and T[3].tolist() == [0, 0, 0, 1]
    t, rpy = translation_and_rpy(T)
    np.testing.assert_allclose(pose["translation_m"], t)
    np.testing.assert_allclose(pose["rotation_rpy_deg"], rpy)
    if failed:
        with pytest.raises(DataError, match="failed its quality check"):
            read_extrinsic(out / "extrinsic.yaml")
        assert not (out / "extrinsic_kitti.txt").exists()
    else:
        np.testing.assert_array_equal(read_extrinsic(out / "extrinsic.yaml"), T)
        tr = (out / "extrinsic_kitti.txt").read_text().strip()
        assert tr.startswith("Tr: ") and len(tr.split()) == 13
        np.testing.assert_allclose(read_extrinsic(out / "extrinsic_kitti.txt"), T, atol=1e-11)
    rows = read_rows(out / "frames.csv")
    assert len(rows) == n_rows
    for col in (
        "round",
        "frame_id",
        "status",
        "tx_m",
        "qw",
        "corr_roll_deg",
        "T_23",
        "mean_sigma_px",
        "rms_px",
        "kept_points",
        "weight",
    ):
        assert col in rows[0]
    assert all(("E_t" in r and "E_r" in r and "start_E_t" in r) == has_truth for r in rows)
    html = (out / "report.html").read_text()
    images = [p.split("'")[0] for p in html.split("src='")[1:]]
    assert "figures/quality.png" in images and any(p.startswith("figures/overlay_") for p in images)
    assert ("figures/error_vs_quality.png" in images) == has_truth
    for p in images:
        assert (out / p).is_file() and (out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return doc, rows


# -- end to end ------------------------------------------------------------------------------
@pytest.mark.real_data
def test_real_kitti_raw_with_a_known_perturbation(checkpoint, data_root, tmp_path, capsys):
    perturb = [0.05, -0.03, 0.02, 1.0, -2.0, 1.5]
    out = tmp_path / "out"
    argv = ["--ckpt", str(checkpoint), "--data", str(data_root / "kitti_raw"), "--kind", "kitti_raw",
            "--date", "2011_09_26", "--drive", "unknown", "--perturb", *map(str, perturb), "--out", str(out),
            "--image-size", "64", "208", "--max-points", "3000", "--batch-size", "10", "--overlays", "1",
            "--no-progress", "--threads", "1"]  # fmt: skip
    # The untrained model's correction ignores the image: the image-swap check fails, and so does the run.
    assert calibrate_main(argv) == 3
    doc, rows = check_outputs(out, n_rows=20, has_truth=True)
    assert doc["quality"]["verdict"] == "failed"
    assert "image_check_failed" in [r["code"] for r in doc["quality"]["reasons"]]
    assert len({r["frame_id"] for r in rows}) == 20 and all(
        r["status"] in ("inlier", "rejected") for r in rows
    )
    # The starting error is the perturbation: T_start = T_gt inv(dT) -> inv(T_start) T_gt = dT
    # (to ~1e-7: KITTI's 7-digit rotation is not exactly orthonormal).
    dT = perturbation_from_parameters(torch.tensor([perturb], dtype=torch.float64))[0].numpy()
    expected_E_t = 100 * np.linalg.norm(perturb[:3])
    for r in rows:
        assert float(r["start_E_t"]) == pytest.approx(expected_E_t, rel=1e-6)
        assert float(r["start_E_r"]) == pytest.approx(np.linalg.norm(perturb[3:]), rel=1e-6)
    assert doc["errors"]["initial"]["E_t"] == pytest.approx(expected_E_t, rel=1e-6)
    # The final error is the aggregate's distance from the dataset's own calibration.
    T_gt = KittiRaw(data_root / "kitti_raw", "2011_09_26", "unknown")[0].T_cam_lidar
    T = np.array(doc["rejected"]["T_cam_lidar"])
    assert doc["errors"]["final"]["E_t"] == pytest.approx(
        100 * np.linalg.norm((np.linalg.inv(T) @ T_gt)[:3, 3]), rel=1e-6
    )
    start = np.array(doc["initial"]["T_cam_lidar"])
    np.testing.assert_allclose(start, T_gt @ np.linalg.inv(dT), atol=1e-12)
    printed = capsys.readouterr().out
    assert "of 20 frames used" in printed and f"E_t {expected_E_t:.2f} ->" in printed
    assert "quality: FAILED" in printed and "Tr: " not in printed


def test_default_image_size_frame_selection_and_progress_bar(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=4)
    argv = ["--data", str(rig), "--frames", "2", "--min-points", "200", "--overlays", "1", "--threads", "1", *NO_CHECKS]
    # No training size known: the frame size rounded down to multiples of 8 (80 x 256).
    assert calibrate_main(["--ckpt", str(checkpoint), "--out", str(tmp_path / "a"), *argv]) == 0
    assert "round 1/1" in capsys.readouterr().err  # the progress bar
    doc = yaml.safe_load((tmp_path / "a" / "extrinsic.yaml").read_text())
    assert doc["image_size"] == [80, 256]
    assert [r["index"] for r in read_rows(tmp_path / "a" / "frames.csv")] == ["0", "3"]  # spread evenly
    # A LightningCLI run folder: the training size from its config.yaml.
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(checkpoint.read_bytes())
    (run / "config.yaml").write_text(yaml.safe_dump({"data": {"image_size": [64, 192]}}))
    assert (
        calibrate_main(
            ["--ckpt", str(run / "checkpoints" / "last.ckpt"), "--out", str(tmp_path / "b"), *argv]
        )
        == 0
    )
    assert yaml.safe_load((tmp_path / "b" / "extrinsic.yaml").read_text())["image_size"] == [64, 192]


def test_rig_folder_two_rounds_and_the_aggregate_is_the_weighted_inlier_mean(checkpoint, tmp_path):
    rig = write_rig(tmp_path / "rig")
    dT = perturbation_from_parameters(
        torch.tensor([[0.04, 0.02, -0.03, 1.0, 0.5, -1.5]], dtype=torch.float64)
    )[0].numpy()
    write_extrinsic_yaml(tmp_path / "initial.yaml", T_TRUE @ np.linalg.inv(dT))
    (tmp_path / "truth.json").write_text(str(T_TRUE.tolist()))
    out = tmp_path / "out"
    argv = ["--ckpt", str(checkpoint), "--data", str(rig), "--initial", str(tmp_path / "initial.yaml"),
            "--ground-truth", str(tmp_path / "truth.json"), "--out", str(out), "--iterations", "2",
            "--image-size", "64", "256", "--min-points", "200", "--overlays", "2", "--no-progress", "--threads", "1",
            *NO_CHECKS]  # fmt: skip
    assert calibrate_main(argv) == 0
    doc, rows = check_outputs(out, n_rows=8, has_truth=True)
    assert [r["round"] for r in rows] == ["1"] * 4 + ["2"] * 4
    assert len(doc["rounds"]) == 2
    # Round 2 starts every frame from round 1's aggregate.
    round1 = np.array(doc["rounds"][0]["T_cam_lidar"])
    q1 = Rotation.from_matrix(round1[:3, :3]).as_quat()[[3, 0, 1, 2]]
    for r in rows[4:]:
        np.testing.assert_allclose(
            [float(r[c]) for c in ("start_tx_m", "start_ty_m", "start_tz_m")], round1[:3, 3], atol=1e-12
        )
        q = np.array([float(r[c]) for c in ("start_qw", "start_qx", "start_qy", "start_qz")])
        assert abs(float(q @ q1)) == pytest.approx(1.0, abs=1e-12)  # the same rotation (q ~ -q)
    # The final extrinsic is the weighted Karcher mean of round 2's inliers (independent log map).
    T = np.array(doc["T_cam_lidar"])
    inliers = [r for r in rows[4:] if r["status"] == "inlier"]
    assert inliers
    tangent = sum(float(r["weight"]) * se3_log_scipy(np.linalg.inv(T) @ frame_T(r)) for r in inliers)
    assert np.abs(tangent).max() < 1e-9
    # Quality weights are kept / (sigma^2 + rms^2), normalised over the frames used.
    raw = np.array(
        [
            float(r["kept_points"]) / (float(r["mean_sigma_px"]) ** 2 + float(r["rms_px"]) ** 2)
            for r in rows[4:]
        ]
    )
    np.testing.assert_allclose([float(r["weight"]) for r in rows[4:]], raw / raw.sum(), rtol=1e-9)


def test_a_frame_with_no_points_in_view_is_reported_and_skipped(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=4, behind=(2,))
    out = tmp_path / "out"
    argv = ["--ckpt", str(checkpoint), "--data", str(rig), "--out", str(out), "--image-size", "64", "256",
            "--min-points", "200", "--overlays", "1", "--no-progress", "--threads", "1", *NO_CHECKS]  # fmt: skip
    assert calibrate_main(argv) == 0
    err = capsys.readouterr().err
    assert str(rig / "points" / "000002.bin") in err and "no points in view" in err
    _, rows = check_outputs(out, n_rows=4, has_truth=False)  # own rig without --ground-truth
    status = {r["frame_id"]: r["status"] for r in rows}
    assert status["000002"] == "skipped"
    assert all(status[f] in ("inlier", "rejected") for f in ("000000", "000001", "000003"))
    assert "000002.bin" in next(r for r in rows if r["frame_id"] == "000002")["message"]


# -- bad input: exit code 2, one line naming the file or option (test_calibration_cli_errors.py) ---
def run_bad(argv, capsys, entry=calibrate_main):
    code = entry(argv)
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith("dxq calibrate: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert all(line.startswith("dxq calibrate: ") for line in err.splitlines() if line.strip()), err
    return lines[0]


def base_argv(checkpoint, data, out, *extra):
    return ["--ckpt", str(checkpoint), "--data", str(data), "--out", str(out), "--image-size", "64", "256",
            "--min-points", "200", "--no-progress", "--threads", "1", *extra]  # fmt: skip


# -- precision --------------------------------------------------------------------------------
def test_bf16_runs_the_network_in_bfloat16_and_keeps_the_projection_exact(checkpoint, tmp_path, monkeypatch, capsys):
    """``--precision bf16-mixed``: the network's layers compute in bfloat16 (and in float32 without it), and
    the estimate moves, but only a little (an untrained network: a check of the plumbing, not of accuracy;
    the accuracy on real frames is in BENCHMARKS.md). Where bfloat16 is emulated (made so here) a warning
    says so; float32 has none."""
    from dxq_lightning import precision as precision_module
    from dxq_lightning.model import DXQNet

    monkeypatch.setattr(precision_module, "bfloat16_is_slow", lambda device_type: device_type == "cpu")

    rig = write_rig(tmp_path / "rig", n=2)
    dtypes = []
    forward = DXQNet.forward

    def recording(self, image, depth, *args, **kwargs):
        dtypes.append(self.depth_encoder(depth * 0).dtype)  # what a layer computes in, under the same context
        return forward(self, image, depth, *args, **kwargs)

    monkeypatch.setattr(DXQNet, "forward", recording)
    rows = {}
    for precision in ("32-true", "bf16-mixed"):
        dtypes.clear()
        out = tmp_path / precision
        argv = base_argv(checkpoint, rig, out, "--precision", precision, "--batch-size", "2", "--overlays", "0",
                         *NO_CHECKS)  # fmt: skip
        capsys.readouterr()
        assert calibrate_main(argv) == 0
        warned = "--precision bf16-mixed: this CPU has no bfloat16 instructions" in capsys.readouterr().err
        assert warned == (precision == "bf16-mixed")
        rows[precision] = read_rows(out / "frames.csv")
        assert set(dtypes) == {torch.float32 if precision == "32-true" else torch.bfloat16}
    for full, mixed in zip(rows["32-true"], rows["bf16-mixed"]):
        T_full, T_mixed = frame_T(full), frame_T(mixed)
        assert not np.array_equal(T_full, T_mixed)
        np.testing.assert_allclose(T_mixed, T_full, atol=0.02)  # rotation entries and metres


def test_precision_needs_a_known_value_and_a_model(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=1)
    assert "--precision fp8: expected one of 32-true, bf16-mixed" in run_bad(
        base_argv(checkpoint, rig, tmp_path / "o1", "--precision", "fp8"), capsys)
    argv = ["--method", "mi", "--data", str(rig), "--out", str(tmp_path / "o2"), "--precision", "bf16-mixed"]
    assert "--precision bf16-mixed: applies to the model" in run_bad(argv, capsys)


# -- flip averaging ---------------------------------------------------------------------------
def test_flip_averaging_runs_the_network_on_the_mirrored_inputs_too(checkpoint, tmp_path, monkeypatch):
    from dxq_lightning.model import DXQNet

    rig = write_rig(tmp_path / "rig", n=2)
    seen = []
    forward = DXQNet.forward

    def counting(self, image, depth, *args, **kwargs):
        seen.append(image.detach().clone())
        return forward(self, image, depth, *args, **kwargs)

    monkeypatch.setattr(DXQNet, "forward", counting)
    results = {}
    for flag in ("off", "on"):
        seen.clear()
        out = tmp_path / f"out_{flag}"
        argv = base_argv(checkpoint, rig, out, "--flip-averaging", flag, "--batch-size", "2",
                         "--overlays", "0", *NO_CHECKS)  # fmt: skip
        assert calibrate_main(argv) == 0
        results[flag] = (list(seen), read_rows(out / "frames.csv"))
    (images_off, rows_off), (images_on, rows_on) = results["off"], results["on"]
    assert len(images_off) == 1 and len(images_on) == 2  # one batch of two frames, one round
    plain, mirrored = images_on
    assert torch.equal(mirrored, plain.flip(-1))
    T_off = [frame_T(r) for r in rows_off]
    T_on = [frame_T(r) for r in rows_on]
    assert all(not np.allclose(a, b, atol=1e-9) for a, b in zip(T_off, T_on))


def test_flip_averaging_needs_on_or_off_and_a_model(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=1)
    assert calibrate_main(base_argv(checkpoint, rig, tmp_path / "o1", "--flip-averaging", "yes")) == 2
    err = capsys.readouterr().err
    assert "--flip-averaging" in err and "on|off" in err and "'yes'" in err  # the parser's one line
    argv = ["--method", "mi", "--data", str(rig), "--out", str(tmp_path / "o2"), "--flip-averaging", "on"]
    assert "--flip_averaging" in run_bad(argv, capsys)


def test_an_image_size_far_from_the_training_pixels_is_warned_of(checkpoint, tmp_path, capsys):
    """The run folder says the model trained at 64 x 192 (12288 pixels): ``--image_size`` with 2.5x those
    pixels is warned of, naming the option and the ratio; the trained size itself and 2x are not."""
    rig = write_rig(tmp_path / "rig", n=2)
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(checkpoint.read_bytes())
    (run / "config.yaml").write_text(yaml.safe_dump({"data": {"image_size": [64, 192]}}))
    argv = ["--ckpt", str(run / "checkpoints" / "last.ckpt"), "--data", str(rig), "--min-points", "200",
            "--overlays", "0", "--threads", "1", "--no-progress", *NO_CHECKS]  # fmt: skip
    for k, (size, warned) in enumerate([((96, 320), True), ((64, 192), False), ((96, 256), False)]):
        out = tmp_path / f"out{k}"
        assert calibrate_main([*argv, "--out", str(out), "--image_size", *map(str, size)]) == 0
        err = capsys.readouterr().err
        said = f"--image_size {size[0]} {size[1]} gives the network 2.5x the 12288 pixels it was trained with"
        assert (said in err) is warned, err
        assert yaml.safe_load((out / "extrinsic.yaml").read_text())["image_size"] == list(size)


def test_the_size_warning_reads_a_pixel_budget_and_keeps_quiet_without_a_training_size(tmp_path):
    from types import SimpleNamespace

    from dxq_lightning.calibration.methods import untrained_size_message

    args = SimpleNamespace(image_size=(128, 416), ckpt=tmp_path / "model.ckpt")
    budget = {"datamodule_hyper_parameters": {"pixel_budget": 256 * 832}}
    assert "0.25x the 212992 pixels" in untrained_size_message(args, budget, (128, 416))
    assert untrained_size_message(args, budget, (192, 624)) is None  # 0.56x: near enough
    assert untrained_size_message(args, {}, (128, 416)) is None  # nothing says what it was trained at
    args.image_size = None  # the size was derived from the training's
    assert untrained_size_message(args, budget, (128, 416)) is None
