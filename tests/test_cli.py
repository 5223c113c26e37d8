"""`dxq fit` / `dxq test` / `dxq predict` end to end, and config errors that name the key."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest
import yaml
from cli_helpers import synthetic_data, tiny_config, write_config

from dxq_lightning.cli import main
from dxq_lightning.training.metrics import TABLE_KEYS


def _run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def _single_run_dir(root):
    dirs = sorted((root / "lightning_logs").glob("version_*"))
    assert len(dirs) >= 1
    return dirs[-1]


def test_fit_test_predict_on_synthetic_scenes(tmp_path, capsys):
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    code, out, _ = _run(["fit", "--config", str(cfg)], capsys)
    assert code == 0
    ckpts = list((tmp_path / "run").rglob("*.ckpt"))
    names = {p.name for p in ckpts}
    assert "last.ckpt" in names and any(n.startswith("best-epoch") for n in names)  # best-on-val + last

    last = next(p for p in ckpts if p.name == "last.ckpt")
    code, out, _ = _run(["test", "--config", str(cfg), "--ckpt_path", str(last)], capsys)
    assert code == 0
    # The paper-format table, initial and calibrated, every column
    assert "| initial | Mean |" in out and "| calibrated | Mean |" in out
    for key in TABLE_KEYS:
        assert key in out
    run_dir = _single_run_dir(tmp_path / "run")
    rows = list(csv.DictReader((run_dir / "test_results.md").parent.joinpath("test_frames.csv").open()))
    assert len(rows) == 2 and rows[0]["frame_id"].startswith("synthetic/s3/")
    initial = [float(r["initial_E_r"]) for r in rows]
    assert all(0 < e <= 5 * 3**0.5 for e in initial)  # +-5 deg per axis
    fit = json.loads((run_dir / "uncertainty_fit.json").read_text())
    assert {"slope", "r2", "p_value", "spearman", "n"} <= fit.keys()

    code, _, _ = _run(
        [
            "predict",
            "--config",
            str(cfg),
            "--ckpt_path",
            str(last),
            "--data.predict",
            json.dumps(synthetic_data()["test"]),
        ],
        capsys,
    )
    assert code == 0
    predictions = list(csv.DictReader(_single_run_dir(tmp_path / "run").joinpath("predictions.csv").open()))
    assert (
        len(predictions) == 2 and {"T_pred_00", "mean_sigma_kept", "calibrated_E_r"} <= predictions[0].keys()
    )


def test_fit_without_a_logger_runs(tmp_path, capsys):
    """``--trainer.logger false``: no learning-rate monitor to feed, and still checkpoints."""
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    code, _, err = _run(["fit", "--config", str(cfg), "--trainer.logger", "false"], capsys)
    assert code == 0, err
    assert any(p.name == "last.ckpt" for p in (tmp_path / "run").rglob("*.ckpt"))


def test_last_checkpoint_holds_the_final_step_between_its_triggers(tmp_path, capsys):
    """Saving every 2 steps, a 3-step run still ends with last.ckpt at step 3, not step 2
    (Lightning alone saves at the multiples only: the final steps' weights would be lost)."""
    import torch

    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data(num_train=6)))
    argv = ["fit", "--config", str(cfg), "--trainer.max_steps", "3", "--last_checkpoint.every_n_train_steps", "2"]
    code, _, err = _run(argv, capsys)
    assert code == 0, err
    (last,) = [p for p in (tmp_path / "run").rglob("*.ckpt") if p.name == "last.ckpt"]
    assert torch.load(last, map_location="cpu", weights_only=True)["global_step"] == 3


def test_test_under_bf16_mixed_precision_runs_and_keeps_the_geometry_exact(tiny_trained_run, tmp_path, capsys, monkeypatch):
    """``--trainer.precision bf16-mixed``: the network runs in bfloat16, the rendering and the pose
    layer do not, so the initial errors (ground truth and perturbations only) match float32's to
    the printed digit and the calibrated ones are finite. On a CPU where bfloat16 is emulated (made
    so here, whatever this machine is) the run says so at its start; float32 does not."""
    from dxq_lightning import precision as precision_module

    monkeypatch.setattr(precision_module, "bfloat16_is_slow", lambda device_type: device_type == "cpu")
    cfg, ckpt = tiny_trained_run
    rows = {}
    for precision in ("32-true", "bf16-mixed"):
        root = tmp_path / precision
        argv = ["test", "--config", str(cfg), "--ckpt_path", str(ckpt), "--trainer.precision", precision]
        code, out, err = _run(argv + ["--trainer.default_root_dir", str(root)], capsys)
        warned = "warning: --trainer.precision bf16-mixed: this CPU has no bfloat16 instructions" in err
        assert warned == (precision == "bf16-mixed")
        assert code == 0, err
        assert "| calibrated | Mean |" in out
        rows[precision] = list(csv.DictReader(next(root.rglob("test_frames.csv")).open()))
    assert len(rows["bf16-mixed"]) == len(rows["32-true"]) > 0
    for full, mixed in zip(rows["32-true"], rows["bf16-mixed"]):
        assert mixed["initial_E_r"] == full["initial_E_r"] and mixed["initial_E_t"] == full["initial_E_t"]
        assert all(math.isfinite(float(mixed[k])) for k in ("calibrated_E_r", "calibrated_E_t"))


@pytest.mark.real_data
def test_fit_and_test_on_real_frames(tmp_path, capsys, data_root):
    data = {
        "train": {
            "kind": "kitti_raw",
            "root": str(data_root / "kitti_raw"),
            "date": "2011_09_26",
            "sequences": ["unknown"],
            "stop": 4,
        },
        "val": {
            "kind": "kitti_odometry",
            "root": str(data_root / "kitti_odometry_from_raw"),
            "sequences": ["99"],
            "stop": 2,
        },
        "test": {
            "kind": "kitti360",
            "root": str(data_root / "kitti360"),
            "sequences": ["2013_05_28_drive_unknown_sync"],
            "stop": 2,
        },
    }
    cfg = write_config(tmp_path / "real.yaml", tiny_config(tmp_path / "run", data))
    code, out, _ = _run(["fit", "--config", str(cfg), "--test_after_fit", "true"], capsys)
    assert code == 0
    assert "| calibrated | Mean |" in out and "| Median |" in out
    rows = list(csv.DictReader(_single_run_dir(tmp_path / "run").joinpath("test_frames.csv").open()))
    assert [r["frame_id"] for r in rows] == [
        "2013_05_28_drive_unknown_sync/0000003000",
        "2013_05_28_drive_unknown_sync/0000003001",
    ]


def test_print_config_shows_the_paper_defaults(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", "configs/kitti_odometry.yaml", "--data.root", ".", "--print_config"])
    assert exit_info.value.code == 0
    config = yaml.safe_load(capsys.readouterr().out)
    assert config["model"]["optim"]["lr"] == 3.0e-5 and config["model"]["optim"]["weight_decay"] == 4.0e-4
    assert config["trainer"]["devices"] == 4 and config["data"]["batch_size"] == 8
    assert config["data"]["train"]["sequences"][0] == "01" and config["data"]["test"]["sequences"] == ["00"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (["--model.no_such_option", "1"], "no_such_option"),
        (["--model.network.iterations", "many"], "model.network.iterations"),
        (["--data.image_size", "[100, 208]"], "data.image_size"),
        (["--data.train.root", "/no/such/kitti", "--data.train.kind", "kitti_object"], "/no/such/kitti"),
        (["--data.train.kind", "velodyne_magic"], "data.train.kind"),
    ],
)
def test_bad_configs_fail_fast_naming_the_key(tmp_path, override, message):
    """Run as a user would (a fresh process): a one-line error, exit code 2, no traceback."""
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    proc = subprocess.run(
        [sys.executable, "-m", "dxq_lightning.cli", "fit", "--config", str(cfg), *override],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()  # nothing started


def _shrunk_synthetic_cpu(subcommand, tmp_path, *extra):
    """``configs/synthetic_cpu.yaml`` made tiny: 64 x 208 scenes, two of each evaluation block."""
    tiny = "[64, 208]"
    return [
        subcommand,
        "--config", "configs/synthetic_cpu.yaml",
        "--trainer.default_root_dir", str(tmp_path / "run"),
        "--trainer.enable_progress_bar", "false",
        "--model.network.iterations", "2",
        "--data.train.render_size", tiny,
        "--data.val.num_frames", "2",
        "--data.val.render_size", tiny,
        "--data.test.num_frames", "2",
        "--data.test.render_size", tiny,
        "--data.image_size", tiny,
        "--data.batch_size", "2",
        *extra,
    ]  # fmt: skip


def test_the_synthetic_cpu_config_runs_shrunk(tmp_path, capsys):
    """configs/synthetic_cpu.yaml as shipped, only made tiny: every key it sets is valid, the
    training scenes are cached, the pose prior is on, and fit ends with the test table."""
    argv = _shrunk_synthetic_cpu(
        "fit",
        tmp_path,
        "--trainer.max_epochs", "1",
        "--data.train.num_frames", "4",
        "--data.train.root", str(tmp_path / "cache"),
    )  # fmt: skip
    code, out, _ = _run(argv, capsys)
    assert code == 0
    assert "| calibrated | Mean |" in out
    assert (tmp_path / "cache" / "COMPLETE").is_file()
    hparams = yaml.safe_load(_single_run_dir(tmp_path / "run").joinpath("hparams.yaml").read_text())
    assert hparams["pose_layer"]["prior_strength"] > 0 and hparams["loss"]["nll_beta"] == 1.0


@pytest.mark.parametrize(
    ("subcommand", "read", "other"),
    [("validate", "val_cache", "test_cache"), ("test", "test_cache", "val_cache")],
)
def test_evaluation_does_not_write_the_training_cache(tmp_path, capsys, subcommand, read, other):
    """Only `fit` reads the training scenes: `dxq validate` / `dxq test` must not spend minutes
    rendering them into `data.train.root` (nor race another run writing the same cache)."""
    argv = _shrunk_synthetic_cpu(
        subcommand,
        tmp_path,
        "--data.train.root", str(tmp_path / "train_cache"),
        "--data.val.root", str(tmp_path / "val_cache"),
        "--data.test.root", str(tmp_path / "test_cache"),
    )  # fmt: skip
    code, _, _ = _run(argv, capsys)
    assert code == 0
    assert not (tmp_path / "train_cache").exists()
    assert (tmp_path / read / "COMPLETE").is_file()  # the block it evaluates on is still cached
    assert not (tmp_path / other).exists()
