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


def test_a_float16_release_is_half_the_file_and_tests_like_the_float32_one(tiny_trained_run, tmp_path, capsys):
    """``weights_dtype="float16"``: every floating-point weight rounded to half precision (half the bytes), read
    back as float32 by every consumer, so ``dxq test`` gives the float32 release's errors to within the rounding."""
    cfg, ckpt = tiny_trained_run
    full, half = tmp_path / "full.ckpt", tmp_path / "half.ckpt"
    export_release_checkpoint(ckpt, full)
    export_release_checkpoint(ckpt, half, weights_dtype="float16")
    stored = torch.load(half, map_location="cpu", weights_only=True)["state_dict"]
    trained = torch.load(full, map_location="cpu", weights_only=True)["state_dict"]
    weights = [k for k, v in trained.items() if v.is_floating_point()]
    assert all(stored[k].dtype == torch.float16 for k in weights)
    assert all(torch.equal(stored[k], trained[k]) for k in trained if k not in weights)  # counters as they were
    assert sum(stored[k].nbytes for k in weights) * 2 == sum(trained[k].nbytes for k in weights)
    from dxq_lightning.model.checkpoint import read_checkpoint

    read = read_checkpoint(half)["state_dict"]
    for k in weights:  # float32 again, within float16's rounding of the trained value
        assert read[k].dtype == torch.float32
        torch.testing.assert_close(read[k], trained[k], rtol=2**-11, atol=2**-24)
    rows_full = _test_rows(cfg, full, tmp_path / "a", capsys)
    rows_half = _test_rows(cfg, half, tmp_path / "b", capsys)
    for a, b in zip(rows_full, rows_half, strict=True):
        assert abs(float(a["calibrated_E_r"]) - float(b["calibrated_E_r"])) < 0.01  # degrees
        assert abs(float(a["calibrated_E_t"]) - float(b["calibrated_E_t"])) < 0.1  # centimetres
    with pytest.raises(ValueError, match="weights dtype 'int8'"):
        export_release_checkpoint(ckpt, tmp_path / "x.ckpt", weights_dtype="int8")
    # a weight float16 cannot hold is refused, with its name, rather than stored as inf
    huge = torch.load(full, map_location="cpu", weights_only=True)
    name = weights[0]
    huge["state_dict"][name] = huge["state_dict"][name].clone().fill_(1e5)
    torch.save(huge, tmp_path / "huge.ckpt")
    with pytest.raises(ValueError, match=rf"huge\.ckpt: {name} holds a value beyond torch.float16's range"):
        export_release_checkpoint(tmp_path / "huge.ckpt", tmp_path / "y.ckpt", weights_dtype="float16")
    assert not (tmp_path / "y.ckpt").exists()
