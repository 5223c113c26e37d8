"""The shipped model (checkpoints/dxq_small_synthetic.ckpt) corrects held-out synthetic scenes."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from dxq_lightning.cli import main

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "dxq_small_synthetic.ckpt"


def test_shipped_checkpoint_is_a_small_safe_release():
    assert CHECKPOINT.stat().st_size < 10 * 1024**2
    checkpoint = torch.load(CHECKPOINT, map_location="cpu", weights_only=True)
    assert "optimizer_states" not in checkpoint
    assert checkpoint["hyper_parameters"]["size"] == "small"
    assert checkpoint["hyper_parameters"]["refinement_rounds"] == 4  # chosen on the validation scenes


def test_shipped_checkpoint_corrects_held_out_scenes(tmp_path, capsys):
    # scenes and perturbations of seeds used nowhere else (training 100, validation 200, test 300)
    argv = [
        "test",
        "--config", "configs/synthetic_cpu.yaml",
        "--ckpt_path", str(CHECKPOINT),
        "--data.test.seed", "31337",
        "--data.test.num_frames", "6",
        "--data.test_seed", "11",
        "--trainer.default_root_dir", str(tmp_path),
        "--trainer.enable_progress_bar", "false",
    ]  # fmt: skip
    assert main(argv) == 0
    assert "| calibrated | Mean |" in capsys.readouterr().out
    rows = list(csv.DictReader(next(tmp_path.rglob("test_frames.csv")).open()))
    assert len(rows) == 6

    def mean(key):
        return sum(float(r[key]) for r in rows) / len(rows)

    # rotation and yaw (the horizontal flow) at least halved on average, and for most frames
    assert mean("calibrated_E_r") < 0.5 * mean("initial_E_r")
    assert mean("calibrated_E_yaw") < 0.5 * mean("initial_E_yaw")
    better = sum(float(r["calibrated_E_r"]) < float(r["initial_E_r"]) for r in rows)
    assert better >= 5
    # the translation at least a third lower on average (the held-out test sets: about half)
    assert mean("calibrated_E_t") < (2 / 3) * mean("initial_E_t")
