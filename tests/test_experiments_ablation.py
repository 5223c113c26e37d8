"""`experiments/ablation_cpu.py --quick` runs every path: three variants, four test sets, fine-tuning."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "ablation_cpu.py"


@pytest.mark.real_data
@pytest.mark.slow
def test_quick_ablation_writes_tables_and_plots(tmp_path, data_root):
    out = tmp_path / "ablation"
    proc = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--quick",
            "--data",
            str(data_root),
            "--out",
            str(out),
            "--threads",
            "1",
            "--pose-prior",
            "1",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = (out / "ablation.md").read_text()
    for name in (
        "Exp.0 synthetic",
        "Exp.2 KITTI (scene change)",
        "Exp.1 right camera",
        "Exp.3 KITTI-360",
        "Exp.3 KITTI-360 after fine-tuning",
    ):
        assert f"### {name}" in report
    for label in (
        "base (flow loss, EPnP-RANSAC)",
        "+ differentiable loss",
        "+ quality aware (DXQ-Net)",
        "fine-tune",
    ):
        assert label in report
    data = json.loads((out / "ablation.json").read_text())
    results = data["results"]
    assert data["meta"]["pose_prior"] == 1.0 and "--pose-prior 1" in data["meta"]["command"]
    assert set(results["Exp.0 synthetic"]) == {"base", "diff", "full"}
    full = results["Exp.0 synthetic"]["full"]
    # the table's numbers are the per-frame errors the run measured
    initial_mean = sum(full["initial"]["E_r"]) / len(full["initial"]["E_r"])
    assert "| initial | " in report and f"{initial_mean:.3f}" in report
    assert 0 < initial_mean < 5 * 3**0.5
    for png in ("ablation_error_cdf.png", "ablation_uncertainty_scatter.png"):
        assert (out / png).stat().st_size > 10_000
