"""``dxq calibrate`` estimates its peak memory before running and fits the run into it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from cli_helpers import BENCHMARKS
from test_calibration_cli import checkpoint, write_rig  # noqa: F401 -- checkpoint is a fixture

import dxq_lightning.calibration.pipeline as calibrate_module
from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration.memory import estimate_peak_bytes, fit_to_memory
from dxq_lightning.calibration import load_model


def _measured_peak(H, W, corr):
    """Peak RSS growth of one forward pass of the small network, in a fresh process."""
    out = subprocess.run(
        [sys.executable, str(BENCHMARKS / "calibrate_memory.py"), "--size", "small", "--iterations", "2",
         "--one", str(H), str(W), "1", corr],
        check=True, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(("H", "W", "corr"), [(128, 416, "all_pairs"), (256, 832, "all_pairs"), (256, 832, "on_demand")])
def test_the_estimate_bounds_the_measured_peak_loosely(H, W, corr):
    measured = _measured_peak(H, W, corr)
    estimate = estimate_peak_bytes((H, W), 1, corr)
    assert 0.3 * estimate < measured < 1.5 * estimate, (measured, estimate)


def test_the_correlation_volume_term():
    """all_pairs minus on_demand is the float32 volume of every pixel pair at 1/8, with its pyramid."""
    H, W = 1080 // 8 * 8, 1920
    n = (H // 8) * (W // 8)
    pyramid = sum((n * n) / 4**level for level in range(4)) * 4
    volume = estimate_peak_bytes((H, W), 1, "all_pairs") - estimate_peak_bytes((H, W), 1, "on_demand")
    assert volume == pytest.approx(pyramid, rel=1e-9) and volume > 4e9  # 4.2 GB for the 1080p frame
    assert estimate_peak_bytes((H, W), 4, "all_pairs") == pytest.approx(4 * estimate_peak_bytes((H, W), 1, "all_pairs"), rel=1e-9)


def test_fit_to_memory_lowers_the_batch_then_switches_correlation(checkpoint):
    module, _ = load_model(checkpoint)
    size = (256, 832)
    at = {(b, c): estimate_peak_bytes(size, b, c) for b in (1, 2, 3, 4) for c in ("all_pairs", "on_demand")}
    gib = 2**30
    warnings: list[str] = []
    assert fit_to_memory(module, size, 4, None, 1.01 * at[4, "all_pairs"] / gib, warnings.append) == 4
    assert module.net.corr == "all_pairs" and warnings == []
    assert fit_to_memory(module, size, 4, None, 1.01 * at[2, "all_pairs"] / gib, warnings.append) == 2
    assert module.net.corr == "all_pairs" and "--batch_size 2" in warnings.pop()
    limit = (at[1, "on_demand"] + at[1, "all_pairs"]) / 2 / gib  # only on_demand fits
    assert at[1, "on_demand"] < at[1, "all_pairs"]
    assert fit_to_memory(module, size, 4, None, limit, warnings.append) == 1
    assert module.net.corr == "on_demand" and "corr on_demand" in warnings.pop()
    with pytest.raises(calibrate_module.CalibrateError, match="--image_size 256 832"):
        fit_to_memory(module, size, 4, None, 0.5 * at[1, "on_demand"] / gib)


def _argv(checkpoint, rig, out, *extra):
    return ["--ckpt", str(checkpoint), "--data", str(rig), "--out", str(out), "--min-points", "200",
            "--overlays", "0", "--no-progress", "--threads", "1", "--image-check-frames", "0",
            "--start-check", "off", *extra]  # fmt: skip


def test_an_absurd_image_size_is_one_line_before_any_frame_runs(checkpoint, tmp_path, capsys, monkeypatch):
    rig = write_rig(tmp_path / "rig", n=2)
    ran = []
    import dxq_lightning.calibration.rounds as rounds_module

    monkeypatch.setattr(rounds_module, "estimate_frames", lambda *a, **k: ran.append(1))
    code = calibrate_main(_argv(checkpoint, rig, tmp_path / "out", "--image-size", "8000", "8000", "--memory-limit-gb", "16"))
    lines = [line for line in capsys.readouterr().err.strip().splitlines() if line.startswith("dxq")]
    assert code == 2 and len(lines) == 1 and "--image_size 8000 8000" in lines[0] and "GiB" in lines[0]
    assert ran == [] and not (tmp_path / "out").exists()


def test_the_on_demand_fallback_gives_the_same_extrinsic(checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=3)
    size = (64, 256)
    limit = (estimate_peak_bytes(size, 1, "on_demand") + estimate_peak_bytes(size, 1, "all_pairs")) / 2 / 2**30
    common = ("--image-size", "64", "256", "--batch-size", "3")
    assert calibrate_main(_argv(checkpoint, rig, tmp_path / "a", *common)) == 0
    assert calibrate_main(_argv(checkpoint, rig, tmp_path / "b", *common, "--memory-limit-gb", repr(limit))) == 0
    assert "using --batch_size 1 and corr on_demand" in capsys.readouterr().err
    a, b = (np.array(yaml.safe_load((tmp_path / d / "extrinsic.yaml").read_text())["T_cam_lidar"]) for d in "ab")
    np.testing.assert_allclose(a, b, atol=1e-5)  # same numbers, less memory
