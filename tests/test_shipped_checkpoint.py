"""The shipped model (checkpoints/dxq_small_synthetic.ckpt) corrects held-out synthetic scenes."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from dxq_lightning.cli import main
from dxq_lightning.model.config import nested_hparams
from dxq_lightning.training.checkpoints import load_network_weights
from dxq_lightning.training.module import DXQNetModule

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "dxq_small_synthetic.ckpt"


@pytest.mark.parametrize("path", sorted(CHECKPOINT.parent.glob("*.ckpt")), ids=lambda path: path.name)
def test_every_committed_checkpoint_is_small_and_loads_safely(path):
    # the shipped model and any stage kept as the start of the next one (checkpoints/README.md)
    assert path.stat().st_size < 10 * 1024**2
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert "optimizer_states" not in checkpoint
    # what `--model.init_from` does with it: the weights fit the network its hyper-parameters describe
    # (flat files from before the settings were nested, and nested ones, both)
    hparams = nested_hparams(checkpoint["hyper_parameters"])
    network = {k: hparams["network"][k] for k in ("size", "size_config") if hparams["network"].get(k) is not None}
    module = DXQNetModule.from_hparams(dict(network=network))
    load_network_weights(module, path)
    assert len(checkpoint["datamodule_hyper_parameters"]["image_size"]) == 2  # `dxq calibrate` reads it


def test_shipped_checkpoint_holds_its_inference_settings():
    checkpoint = torch.load(CHECKPOINT, map_location="cpu", weights_only=True)
    assert checkpoint["hyper_parameters"]["size"] == "small"
    assert checkpoint["hyper_parameters"]["refinement_rounds"] == 4  # chosen on the validation scenes


def test_the_random_rig_model_holds_its_inference_settings_and_pixel_budget():
    checkpoint = torch.load(CHECKPOINT.parent / "dxq_small_anyrig.ckpt", map_location="cpu", weights_only=True)
    hparams = nested_hparams(checkpoint["hyper_parameters"])
    assert hparams["network"]["size"] == "small"
    assert hparams["inference"]["refinement_rounds"] == 4
    assert hparams["pose_layer"]["prior_strength"] == 1.0  # chosen on tuning rigs (docs/training_log.md)
    assert hparams["pose_layer"]["huber_delta"] == 3  # likewise
    assert checkpoint["datamodule_hyper_parameters"]["pixel_budget"] == 256 * 832  # each image at its aspect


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
