"""`benchmarks/gpu_smoke.py`, the prepared GPU run, on the CPU and tiny: it trains under AMP,
counts the steps it timed, and prints the curve from its own CSV log."""

from __future__ import annotations

import csv

import pytest
from cli_helpers import load_benchmark

TINY = ["--accelerator", "cpu", "--size", "small", "--image-size", "64", "208", "--iterations", "2"]
TINY += ["--frames", "4", "--val-frames", "2", "--batch-size", "2", "--val-every", "2", "--warmup", "1"]


def test_a_tiny_bf16_run_reports_its_steps_throughput_and_curve(tmp_path, capsys):
    smoke = load_benchmark("gpu_smoke")
    assert smoke.main(TINY + ["--precision", "bf16-mixed", "--steps", "4", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "precision bf16-mixed" in out and "steps: 4 in" in out and "over 3 steps" in out  # 4 minus 1 warm-up
    per_step, samples = (float(x) for x in out.split("s/step")[0].split()[-1:] + [out.split("= ")[1].split()[0]])
    # batch 2, one device; samples/s is printed with one decimal and s/step with three (a slow, loaded
    # machine makes a step take about a second, where that rounding alone is a few per cent)
    assert samples == pytest.approx(2 / per_step, rel=0.02, abs=0.06)
    rows = list(csv.DictReader(next(tmp_path.rglob("metrics.csv")).open()))
    logged = [r for r in rows if r.get("val_E_r_mean")]
    assert len(logged) == 2  # validated after steps 2 and 4
    table = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(table) == sum(any(r.get(k) for k in ("train_loss", "val_E_t_mean")) for r in rows)
    # the scenes are reused by a second run into the same folder (no regeneration)
    stamp = next((tmp_path / "train").rglob("*.bin")).stat().st_mtime_ns
    assert smoke.main(TINY + ["--precision", "32-true", "--steps", "1", "--out", str(tmp_path)]) == 0
    assert next((tmp_path / "train").rglob("*.bin")).stat().st_mtime_ns == stamp


def test_bad_arguments_are_one_line(capsys):
    smoke = load_benchmark("gpu_smoke")
    with pytest.raises(SystemExit):
        smoke.main(["--out", "x", "--frames", "4", "--batch-size", "8"])
    assert "--batch-size 8 exceeds --frames 4" in capsys.readouterr().err
