"""``dxq --help`` lists every command; the tools parse like ``dxq fit`` (``--config``, ``--print_config``).

``calibrate``, ``make-synthetic`` and ``export-checkpoint`` take options spelled as the Lightning
commands do (``--ckpt_path``, ``--image_size``); the spellings of earlier releases still parse to
the same options. Nothing here runs a calibration: only what the parsers make of a command line.
"""

from __future__ import annotations

import pytest
import yaml

from dxq_lightning.cli import COMMANDS, main
from dxq_lightning.cli import calibrate, export, make_synthetic


def test_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("fit", "validate", "test", "predict", "calibrate", "make-synthetic", "export-checkpoint"):
        assert f"  {name} " in out
    assert set(COMMANDS) == {"fit", "validate", "test", "predict", "calibrate", "make-synthetic", "export-checkpoint"}


def test_an_unknown_command_is_one_line(capsys):
    assert main(["calibrat"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "calibrat" in err[0] and "calibrate" in err[0]


def test_no_command_prints_the_overview_and_fails(capsys):
    assert main([]) == 2
    assert "export-checkpoint" in capsys.readouterr().err


def _parsed(module, argv):
    args = module.build_parser().parse_or_exit_code(argv)
    assert not isinstance(args, int), f"exit code {args}"
    return {k: v for k, v in args.as_dict().items() if k not in ("config", "__path__")}


CALIBRATE_OLD = ["--ckpt", "m.ckpt", "--data", "rig", "--out", "o", "--image-size", "64", "256", "--batch-size", "2",
                 "--min-points", "200", "--no-progress", "--start-check", "off", "--flip-averaging", "on",
                 "--max-correction", "0.1", "5", "--ground-truth", "gt.yaml", "--image-check-frames", "0"]  # fmt: skip
CALIBRATE_NEW = ["--ckpt_path", "m.ckpt", "--data", "rig", "--out", "o", "--image_size", "64", "256", "--batch_size", "2",
                 "--min_points", "200", "--progress", "false", "--start_check", "off", "--flip_averaging", "on",
                 "--max_correction", "0.1", "5", "--ground_truth", "gt.yaml", "--image_check_frames", "0"]  # fmt: skip


def test_calibrate_old_spellings_parse_as_the_new():
    new = _parsed(calibrate, CALIBRATE_NEW)
    assert _parsed(calibrate, CALIBRATE_OLD) == new
    assert new["ckpt_path"] == "m.ckpt" and new["image_size"] == [64, 256] and new["progress"] is False
    assert new["start_check"] is False and new["flip_averaging"] is True and new["max_correction"] == [0.1, 5.0]


def test_make_synthetic_old_spellings_parse_as_the_new():
    old = _parsed(make_synthetic, ["--out", "s", "--image-size", "48", "160", "--fov-scan", "--no-shadows",
                                   "--rig-rotation-deg", "1.5", "--camera-image", "depth"])  # fmt: skip
    new = _parsed(make_synthetic, ["--out", "s", "--image_size", "48", "160", "--scan", "fov", "--shadows", "false",
                                   "--rig_rotation_deg", "1.5", "--camera_image", "depth"])  # fmt: skip
    assert old == new and new["scan"] == "fov" and new["shadows"] is False
    assert _parsed(make_synthetic, ["--out", "s"])["scan"] == "full"


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        (calibrate, CALIBRATE_NEW),
        (make_synthetic, ["--out", "s", "--frames", "3", "--scan", "fov"]),
        (export, ["src.ckpt", "dst.ckpt", "--set", "gate_per_axis=true", "--set", "inference.refinement_rounds=2"]),
    ],
    ids=["calibrate", "make-synthetic", "export-checkpoint"],
)
def test_print_config_writes_a_config_that_reads_back(module, argv, tmp_path, capsys):
    assert module.build_parser().parse_or_exit_code([*argv, "--print_config"]) == 0
    printed = capsys.readouterr().out
    config = tmp_path / "options.yaml"
    config.write_text(printed)
    assert isinstance(yaml.safe_load(printed), dict)
    assert _parsed(module, ["--config", str(config)]) == _parsed(module, argv)


def test_a_config_and_the_command_line_stack_in_order(tmp_path):
    config = tmp_path / "calibrate.yaml"
    config.write_text("data: rig\nout: o\niterations: 3\nimage_size: [64, 256]\n")
    assert _parsed(calibrate, ["--config", str(config)])["iterations"] == 3
    assert _parsed(calibrate, ["--config", str(config), "--iterations", "2"])["iterations"] == 2


def test_help_marks_the_old_spellings_deprecated(capsys):
    assert calibrate.calibrate_main(["--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "deprecated spellings" in out and "--ckpt (now --ckpt_path)" in out and "(now --image_size)" in out


@pytest.mark.parametrize(
    ("tool", "argv", "named"),
    [
        ("calibrate", ["--data", "rig", "--out", "o", "--iterations", "many"], "iterations"),
        ("calibrate", ["--data", "rig", "--out", "o", "--start_check", "maybe"], "start_check"),
        ("make-synthetic", ["--out", "s", "--scan", "sideways"], "scan"),
        ("make-synthetic", ["--frames", "2"], "--out"),
        ("export-checkpoint", ["only_one.ckpt"], "SRC DST"),
        ("calibrate", ["--config", "/no/such/options.yaml"], "/no/such/options.yaml"),
    ],
)
def test_bad_tool_options_are_one_line_exit_2(tool, argv, named, capsys):
    assert main([tool, *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"dxq {tool}: error: ") and named in err[0], err


def test_the_lightning_cli_overrides_no_private_method():
    from lightning.pytorch.cli import LightningCLI

    from dxq_lightning.cli.lightning_cli import _lightning_cli_class

    cls = _lightning_cli_class()
    private = [n for n in vars(cls) if n.startswith("_") and not n.startswith("__") and hasattr(LightningCLI, n)]
    assert private == []
