"""The methods behind ``--method`` as one protocol, and the typed summary the outputs are written from."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml
from test_calibration_cli import checkpoint  # noqa: F401 -- a fixture

from dxq_lightning.calibration import CalibrateError, CalibrateOptions, FrameEstimate
from dxq_lightning.calibration.methods import (
    CalibrationMethod,
    DirectMethod,
    ModelMethod,
    ModelThenDirect,
    calibration_method,
)
from dxq_lightning.calibration.outputs import round_rows, summary_lines, write_outputs
from dxq_lightning.calibration.rounds import RoundOutcome, aggregate_round
from dxq_lightning.calibration.summary import CalibrationSummary, build_summary, round_summary

CPU = torch.device("cpu")


def options(tmp_path, **kw):
    return CalibrateOptions(data="rig", out=str(tmp_path / "out"), **kw)


def test_each_method_says_its_rounds_its_model_and_what_it_adds(checkpoint, tmp_path):
    model = calibration_method(options(tmp_path, ckpt=str(checkpoint), iterations=2), CPU)
    both = calibration_method(options(tmp_path, ckpt=str(checkpoint), method="dxq+mi"), CPU)
    direct = calibration_method(options(tmp_path, method="mi"), CPU)
    assert isinstance(model, ModelMethod) and [r.name for r in model.rounds] == ["dxq", "dxq"] and model.name == "dxq"
    assert isinstance(both, ModelThenDirect) and [r.name for r in both.rounds] == ["dxq", "mi"] and both.name == "dxq+mi"
    assert isinstance(direct, DirectMethod) and [r.name for r in direct.rounds] == ["mi"] and direct.calibrator is None
    assert all(isinstance(m, CalibrationMethod) for m in (model, both, direct))
    assert model.calibrator is not None and both.calibrator is both.model.calibrator
    # the model's uncertainty views and image check come with the model, not with the direct fit
    assert both.network_views(options(tmp_path), (64, 208)).calibrator is both.calibrator
    assert direct.network_views(options(tmp_path), (64, 208)) is None
    assert direct.image_check(options(tmp_path), [], None, (64, 208), None, None) is None
    # the default: the model with a checkpoint, else the direct fit
    assert [r.name for r in calibration_method(options(tmp_path, ckpt=str(checkpoint)), CPU).rounds] == ["dxq"]
    assert isinstance(calibration_method(options(tmp_path), CPU), DirectMethod)


def test_a_method_that_cannot_run_names_the_option(checkpoint, tmp_path):
    with pytest.raises(CalibrateError, match="--method dxq: needs --ckpt"):
        calibration_method(options(tmp_path, method="dxq"), CPU)
    with pytest.raises(CalibrateError, match="--flip_averaging: applies to the model"):
        calibration_method(options(tmp_path, method="mi", flip_averaging=True), CPU)
    with pytest.raises(CalibrateError, match="missing.ckpt"):
        calibration_method(options(tmp_path, ckpt=str(tmp_path / "missing.ckpt")), CPU)


T_TRUE = np.array([[0.0, -1.0, 0.0, 0.05], [0.0, 0.0, -1.0, -0.1], [1.0, 0.0, 0.0, -0.3], [0.0, 0.0, 0.0, 1.0]])
OFFSETS = np.array([[0.01, 0.0, 0.0], [0.03, 0.0, 0.0], [0.02, 0.012, 0.0]])  # metres, camera frame


def one_round():
    """Three frames whose estimates differ from the truth by translations only, equal quality."""
    estimates = []
    for i, offset in enumerate(OFFSETS):
        T = T_TRUE.copy()
        T[:3, 3] += offset
        T_start = T_TRUE.copy()
        T_start[:3, 3] += [0.1, 0.0, 0.0]
        estimates.append(FrameEstimate(index=i, frame_id=f"{i:06d}", file=f"{i:06d}.bin", T_source=T_TRUE,
                                       T_start=T_start, T_pred=T, mean_sigma_px=1.0, rms_px=1.0,
                                       kept_points=500, ok=True))  # fmt: skip
    weights, used, result = aggregate_round(estimates, "rig")
    return RoundOutcome("dxq", estimates, weights, used, result), {e.index: e.T_start for e in estimates}


def test_the_summary_is_typed_and_extrinsic_yaml_keeps_its_layout(tmp_path):
    outcome, first_starts = one_round()
    truth = {i: T_TRUE for i in first_starts}
    rows = round_rows(1, outcome.estimates, outcome.weights, outcome.result, outcome.used, truth)
    rounds = [round_summary(1, outcome, first_starts, truth)]
    summary = build_summary("dxq calibrate ...", "m.ckpt", "rig", "folder", "camera", (64, 208), ["dxq"], 3, rows,
                            rounds, truth, first_starts)  # fmt: skip
    assert isinstance(summary, CalibrationSummary) and summary.data == "rig (folder, camera camera)"
    assert summary.frames_used == 3 and summary.frames_rejected == summary.frames_skipped == 0
    # equal weights, no rotation: the aggregate is the mean offset, its error that offset's length
    mean_offset = OFFSETS.mean(0)
    np.testing.assert_allclose(summary.final.T[:3, 3], T_TRUE[:3, 3] + mean_offset, atol=1e-9)
    assert summary.final_errors["E_t"] == pytest.approx(100 * np.linalg.norm(mean_offset), abs=1e-6)
    assert summary.initial_errors["E_t"] == pytest.approx(10.0, abs=1e-6) and summary.final_errors["E_r"] < 1e-6
    # read by key as the mapping it replaces was
    assert summary["final_errors"] is summary.final_errors and summary.get("quality") is None
    assert summary.get("nothing", 1) == 1 and summary.rounds[0]["T"] is summary.rounds[0].T
    with pytest.raises(KeyError):
        summary["nothing"]

    summary.quality = {"verdict": "uncertain", "reasons": [], "uncertainty_95": {"x_cm": 1.0}}
    paths = write_outputs(tmp_path, summary, rows)
    assert [p.name for p in paths] == ["extrinsic.yaml", "extrinsic_kitti.txt", "frames.csv"]
    doc = yaml.safe_load((tmp_path / "extrinsic.yaml").read_text())
    assert list(doc["initial"]) == ["T_cam_lidar", "translation_m", "rotation_quaternion_wxyz",
                                    "rotation_vector_deg", "rotation_rpy_deg"]  # fmt: skip
    assert list(doc["rounds"][0]) == [
        "round", "frames_used", "inliers", "refused", "threshold_cm", "translation_m", "rotation_quaternion_wxyz",
        "rotation_vector_deg", "rotation_rpy_deg", "correction_from_initial", "errors", "skipped", "T_cam_lidar",
    ]  # fmt: skip
    np.testing.assert_allclose(doc["rounds"][0]["T_cam_lidar"], summary.final.T, atol=1e-12)
    assert doc["frames"] == {"total": 3, "used": 3, "rejected": 0, "skipped": 0}
    assert doc["errors"]["final"]["E_t"] == pytest.approx(100 * np.linalg.norm(mean_offset), abs=1e-6)
    summary.paths = paths
    lines = summary_lines(summary)
    assert lines[0] == "dxq calibrate: 3 of 3 frames used (0 rejected, 0 skipped), 1 round(s)"
    assert "quality: UNCERTAIN" in "\n".join(lines) and lines[-1].startswith("  written: ")
    # a failed verdict: no KITTI line, and the result is not the calibration
    summary.quality = {"verdict": "failed", "reasons": [], "uncertainty_95": {"x_cm": 1.0}}
    (tmp_path / "f").mkdir()
    assert summary.failed and "extrinsic_kitti.txt" not in [p.name for p in write_outputs(tmp_path / "f", summary, rows)]
