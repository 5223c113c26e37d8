"""Checkpoints are read safely, and ``--model.*`` options are honoured with ``--ckpt_path``.

A checkpoint with a pickled payload is refused (the payload never runs) under every command that
reads one; inference options given with a checkpoint take effect; options the weights are tied
to must agree with the checkpoint; config errors are one line naming the file or option.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from cli_helpers import synthetic_data, tiny_config, write_config

from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.model.checkpoint import read_checkpoint
from dxq_lightning.cli import main
from dxq_lightning.cli.checkpoint_options import WEIGHT_OPTIONS, merge_checkpoint_hparams


class WritesMarker:
    """Unpickling this object creates a file: a stand-in for code hidden in a checkpoint."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture()
def booby_trapped(tiny_trained_run, tmp_path):
    """A real trained checkpoint plus a payload that would write ``marker`` when unpickled."""
    _, ckpt = tiny_trained_run
    checkpoint = torch.load(ckpt, map_location="cpu", weights_only=True)
    marker = tmp_path / "payload_ran"
    checkpoint["callbacks"] = {"innocent": WritesMarker(marker)}
    path = tmp_path / "trapped.ckpt"
    torch.save(checkpoint, path)
    assert torch.load(path, weights_only=False) and marker.exists()  # the payload is real ...
    marker.unlink()  # ... and is reset before the commands under test read the file
    return path, marker


def _one_line_naming(err: str, path: Path) -> bool:
    """One ``dxq`` line, last, naming ``path``. (In-process, a logging handler that an earlier test
    bound to its captured stream may add noise above it; the subprocess tests check stderr whole.)"""
    lines = [line for line in err.splitlines() if line.strip()]
    ours = [line for line in lines if line.startswith("dxq")]
    return len(ours) == 1 and ours[0] == lines[-1] and str(path) in ours[0]


def _fresh_process(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dxq_lightning.cli", *argv], check=False, capture_output=True, text=True, timeout=120
    )


def _stderr_is_one_line_naming(proc: subprocess.CompletedProcess, path: Path) -> bool:
    lines = proc.stderr.strip().splitlines()
    return len(lines) == 1 and str(path) in lines[0] and "Traceback" not in proc.stderr


def test_read_checkpoint_refuses_a_payload(booby_trapped):
    path, marker = booby_trapped
    with pytest.raises(ValueError, match="refused") as info:
        read_checkpoint(path)
    assert str(path) in str(info.value) and not marker.exists()


def test_calibrate_refuses_a_payload(booby_trapped, tmp_path, capsys):
    path, marker = booby_trapped
    code = calibrate_main(["--ckpt", str(path), "--data", str(tmp_path / "rig"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and _one_line_naming(err, path) and "refused" in err
    assert not marker.exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize("option", ["--ckpt_path", "--model.init_from"])
def test_lightning_commands_refuse_a_payload(booby_trapped, tiny_trained_run, tmp_path, capsys, option):
    path, marker = booby_trapped
    cfg, _ = tiny_trained_run
    command = "test" if option == "--ckpt_path" else "fit"
    root = tmp_path / "run"
    code = main([command, "--config", str(cfg), "--trainer.default_root_dir", str(root), option, str(path)])
    err = capsys.readouterr().err
    assert code == 2 and _one_line_naming(err, path)
    assert not marker.exists() and not root.exists()  # refused before anything ran


def test_a_payload_is_one_line_in_a_fresh_process(booby_trapped, tiny_trained_run, tmp_path):
    path, marker = booby_trapped
    cfg, _ = tiny_trained_run
    proc = _fresh_process("test", "--config", str(cfg), "--ckpt_path", str(path))
    assert proc.returncode == 2 and _stderr_is_one_line_naming(proc, path) and not marker.exists()


def _test_run(cfg, ckpt, root, *options):
    code = main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt), "--trainer.default_root_dir", str(root), *options])
    run_dir = sorted((root / "lightning_logs").glob("version_*"))[-1]
    hparams = yaml.safe_load((run_dir / "hparams.yaml").read_text())
    rows = list(csv.DictReader((run_dir / "test_frames.csv").open()))
    return code, hparams, rows


def test_inference_options_override_the_checkpoint(tiny_trained_run, tmp_path, capsys):
    """The checkpoint says gauss_newton / gate 0.5; the command line wins, and it shows in the results."""
    cfg, ckpt = tiny_trained_run
    trained = torch.load(ckpt, weights_only=True)["hyper_parameters"]["inference"]
    assert trained["pose_solver"] == "gauss_newton" and trained["gate_threshold"] == 0.5
    code, hparams, rows = _test_run(cfg, ckpt, tmp_path / "gn")
    assert code == 0 and hparams["inference"]["pose_solver"] == "gauss_newton"
    assert all(math.isfinite(float(r["rms_px"])) for r in rows)  # the gated GN reports an RMS

    code, hparams, rows = _test_run(
        cfg, ckpt, tmp_path / "epnp", "--model.inference.pose_solver", "epnp_ransac",
        "--model.inference.gate_threshold", "0.3", "--model.pose_layer.iterations", "3", "--model.network.iterations", "1",
    )  # fmt: skip
    capsys.readouterr()
    assert code == 0
    assert (hparams["inference"]["pose_solver"], hparams["inference"]["gate_threshold"]) == ("epnp_ransac", 0.3)
    assert (hparams["pose_layer"]["iterations"], hparams["network"]["iterations"]) == (3, 1)
    assert all(not math.isfinite(float(r["rms_px"] or "nan")) for r in rows)  # EPnP has no RMS


def test_an_inference_option_in_a_config_overrides_the_checkpoint(tiny_trained_run, tmp_path, capsys):
    cfg, ckpt = tiny_trained_run
    extra = write_config(tmp_path / "extra.yaml", {"model": {"inference": {"pose_solver": "epnp_ransac"}}})
    code, hparams, _ = _test_run(cfg, ckpt, tmp_path / "run", "--config", str(extra))
    capsys.readouterr()
    assert code == 0 and hparams["inference"]["pose_solver"] == "epnp_ransac"


@pytest.mark.parametrize(
    ("option", "value"), [("--model.network.size", "paper"), ("--model.network.context_input", "depth"), ("--model.network.radius", "3")]
)
def test_options_that_contradict_the_weights_are_refused(tiny_trained_run, tmp_path, capsys, option, value):
    cfg, ckpt = tiny_trained_run
    root = tmp_path / "run"
    code = main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt), "--trainer.default_root_dir", str(root), option, value])
    err = capsys.readouterr().err
    assert code == 2 and _one_line_naming(err, ckpt)
    assert option.removeprefix("--") in err and "contradicts the trained weights" in err
    assert not root.exists()


def test_merge_rules():
    trained = {
        "network": {"size": "small", "size_config": None},
        "inference": {"pose_solver": "gauss_newton"},
        "optim": {"lr": 1e-4},
    }
    explicit = {"network": {"size": "small", "size_config": {}}, "optim": {"lr": 3e-5}}
    same = merge_checkpoint_hparams(trained, explicit, "m.ckpt")
    assert same == {**explicit, "inference": {"pose_solver": "gauss_newton"}}
    assert merge_checkpoint_hparams(trained, {}, "m.ckpt") == trained
    for key in WEIGHT_OPTIONS:
        section, field = key.split(".")
        with pytest.raises(ValueError, match=f"model.{key}"):
            merge_checkpoint_hparams({section: {field: 1}}, {section: {field: 2}}, "m.ckpt")


def test_init_from_another_size_is_a_config_error(tiny_trained_run, tmp_path, capsys):
    cfg, ckpt = tiny_trained_run
    root = tmp_path / "run"
    code = main(["fit", "--config", str(cfg), "--trainer.default_root_dir", str(root),
                 "--model.init_from", str(ckpt), "--model.network.size", "paper"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and _one_line_naming(err, ckpt) and "model.init_from" in err
    assert not root.exists()


def test_an_image_size_below_the_pyramid_fails_at_config_time(tmp_path, capsys):
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    code = main(["fit", "--config", str(cfg), "--data.image_size", "[32, 208]"])
    err = capsys.readouterr().err
    line = err.strip().splitlines()[-1]
    assert code == 2 and "data.image_size" in line and "at least 64" in line
    assert not (tmp_path / "run").exists()


def test_a_broken_config_among_several_is_named(tmp_path):
    """A fresh process, as a user runs it: one line naming the broken file, exit code 2."""
    good = write_config(tmp_path / "good.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    broken = tmp_path / "broken.yaml"
    broken.write_text("model:\n  size: [small\n")
    proc = _fresh_process("fit", "--config", str(good), "--config", str(broken))
    assert proc.returncode == 2 and _stderr_is_one_line_naming(proc, broken) and "YAML" in proc.stderr


def test_an_unknown_option_is_one_line_without_the_usage(tmp_path):
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    proc = _fresh_process("fit", "--config", str(cfg), "--model.no_such", "1")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "no_such" in lines[0] and "usage" not in proc.stderr
