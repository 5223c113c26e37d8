"""A released checkpoint (weights + hyper-parameters) tests exactly like the training checkpoint."""

from __future__ import annotations

import csv

import pytest
import torch

from dxq_lightning.training.checkpoints import export_release_checkpoint
from dxq_lightning.cli import main


def _test_rows(cfg, ckpt, root, capsys):
    assert main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt), "--trainer.default_root_dir", str(root)]) == 0
    capsys.readouterr()
    frames = next(root.rglob("test_frames.csv"))
    return list(csv.DictReader(frames.open()))


def test_release_checkpoint_is_small_safe_and_tests_identically(tiny_trained_run, tmp_path, capsys):
    cfg, ckpt = tiny_trained_run
    released_path = tmp_path / "release" / "model.ckpt"
    export_release_checkpoint(ckpt, released_path, {"inference.gate_threshold": 0.4})
    released = torch.load(released_path, map_location="cpu", weights_only=True)
    assert "optimizer_states" not in released and "loops" not in released
    assert released_path.stat().st_size < ckpt.stat().st_size
    assert released["hyper_parameters"]["inference"]["gate_threshold"] == 0.4
    # the training size travels with the release (dxq calibrate runs the model at it)
    assert list(released["datamodule_hyper_parameters"]["image_size"]) == [64, 208]
    from dxq_lightning.calibration.estimate import training_image_size

    assert training_image_size(released, released_path) == (64, 208)
    original = torch.load(ckpt, map_location="cpu", weights_only=True)
    for key, value in original["state_dict"].items():
        assert torch.equal(released["state_dict"][key], value)

    # With the training run's gate, the release reproduces the original's test rows exactly.
    same_gate = tmp_path / "same.ckpt"
    export_release_checkpoint(ckpt, same_gate)
    rows_original = _test_rows(cfg, ckpt, tmp_path / "a", capsys)
    rows_released = _test_rows(cfg, same_gate, tmp_path / "b", capsys)
    assert [r["calibrated_E_r"] for r in rows_released] == [r["calibrated_E_r"] for r in rows_original]

    with pytest.raises(ValueError, match="no hyper-parameters named"):
        export_release_checkpoint(ckpt, tmp_path / "x.ckpt", {"not_an_option": 1})


def test_export_checkpoint_command(tiny_trained_run, tmp_path, capsys):
    _, ckpt = tiny_trained_run
    target = tmp_path / "out" / "release.ckpt"
    assert main(["export-checkpoint", str(ckpt), str(target), "--set", "inference.gate_per_axis=true"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert torch.load(target, weights_only=True)["hyper_parameters"]["inference"]["gate_per_axis"] is True
    # the flat names of earlier checkpoints still work
    assert main(["export-checkpoint", str(ckpt), str(target), "--set", "gn_iterations=4"]) == 0
    capsys.readouterr()
    assert torch.load(target, weights_only=True)["hyper_parameters"]["pose_layer"]["iterations"] == 4
    assert main(["export-checkpoint", str(tmp_path / "missing.ckpt"), str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.ckpt" in err[0]
    assert main(["export-checkpoint", str(ckpt), str(target), "--set", "no_such=1"]) == 2
    assert "no hyper-parameters named" in capsys.readouterr().err
