"""Checkpoints in the flat layout of earlier versions (the shipped files) convert and load unchanged.

The settings are nested now (``network``, ``pose_layer``, ``inference``, ``loss``, ``optim``); a flat
checkpoint is read through :func:`~dxq_lightning.model.config.nested_hparams`. The references here
are the flat files themselves: every stored value must land in its group, and a flat checkpoint must
give exactly the numbers of the same weights stored nested.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
import torch

from dxq_lightning.cli import main
from dxq_lightning.model import CalibratorSettings, DXQCalibrator
from dxq_lightning.model.checkpoint import read_checkpoint
from dxq_lightning.model.config import FLAT_NAMES, SECTIONS, NetworkConfig, PoseLayerConfig, nested_hparams
from dxq_lightning.training.checkpoints import export_release_checkpoint
from dxq_lightning.training.module import DXQNetModule
from dxq_lightning.training.settings import LossConfig, OptimConfig

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
# written before the settings were nested (flat) and after (nested); both must load
SHIPPED_FLAT = [CHECKPOINTS / "dxq_small_synthetic.ckpt"]
SHIPPED_NESTED = [CHECKPOINTS / "dxq_small_anyrig.ckpt"]
GROUPS = {
    "network": NetworkConfig,
    "pose_layer": PoseLayerConfig,
    "inference": CalibratorSettings,
    "loss": LossConfig,
    "optim": OptimConfig,
}


def _flat(nested: dict) -> dict:
    """The flat layout of earlier versions (the inverse of the converter, written out here)."""
    back = {target: name for name, target in FLAT_NAMES.items()}
    flat = {k: v for k, v in nested.items() if k not in SECTIONS}
    for section in SECTIONS:
        for field, value in nested.get(section, {}).items():
            flat[back[(section, field)]] = value
    return flat


def test_the_converter_covers_every_setting_once():
    targets = list(FLAT_NAMES.values())
    assert len(targets) == len(set(targets))  # no two flat names for one setting
    fields = {(s, f.name) for s, kind in GROUPS.items() for f in dataclasses.fields(kind)}
    assert set(targets) == fields


@pytest.mark.parametrize("path", SHIPPED_FLAT, ids=lambda p: p.name)
def test_a_shipped_flat_checkpoint_converts_value_by_value_and_loads(path):
    raw = torch.load(path, map_location="cpu", weights_only=True)
    flat = raw["hyper_parameters"]
    assert "network" not in flat  # the shipped files are in the flat layout
    nested = nested_hparams(flat)
    for name, value in flat.items():
        if name in FLAT_NAMES:
            section, field = FLAT_NAMES[name]
            assert nested[section][field] == value, name
        else:
            assert nested[name] == value, name
    module = DXQNetModule.from_hparams(flat)
    module.load_state_dict(raw["state_dict"], strict=True)
    assert module.calibrator.settings == CalibratorSettings(**nested["inference"])
    assert module.pose_layer.prior_strength == flat["pose_prior_strength"]
    assert module.net.iterations == flat["iterations"]
    assert module.criterion.geodesic_weight == flat["pose_weight"]
    # what the readers see: the nested layout
    assert read_checkpoint(path)["hyper_parameters"] == nested


@pytest.mark.parametrize("path", SHIPPED_NESTED, ids=lambda p: p.name)
def test_a_shipped_nested_checkpoint_reads_unchanged_and_loads(path):
    raw = torch.load(path, map_location="cpu", weights_only=True)
    hparams = raw["hyper_parameters"]
    assert set(GROUPS) <= set(hparams)  # written in the nested layout
    assert nested_hparams(hparams) == hparams  # the converter leaves it as it is
    module = DXQNetModule.from_hparams(hparams)
    module.load_state_dict(raw["state_dict"], strict=True)
    assert module.calibrator.settings == CalibratorSettings(**hparams["inference"])
    assert module.pose_layer.prior_strength == hparams["pose_layer"]["prior_strength"]
    assert module.net.iterations == hparams["network"]["iterations"]
    assert read_checkpoint(path)["hyper_parameters"] == hparams


def test_a_flat_training_checkpoint_tests_calibrates_and_fine_tunes_like_the_nested_one(
    tiny_trained_run, tmp_path, capsys
):
    cfg, ckpt = tiny_trained_run
    nested = torch.load(ckpt, map_location="cpu", weights_only=True)
    assert set(SECTIONS) <= set(nested["hyper_parameters"])
    flat = {**nested, "hyper_parameters": _flat(nested["hyper_parameters"])}
    flat_path = tmp_path / "flat.ckpt"
    torch.save(flat, flat_path)

    def rows(path, root):
        argv = ["test", "--config", str(cfg), "--ckpt_path", str(path), "--trainer.default_root_dir", str(root)]
        assert main(argv) == 0
        capsys.readouterr()
        return list(csv.DictReader(next(root.rglob("test_frames.csv")).open()))

    assert rows(flat_path, tmp_path / "flat") == rows(ckpt, tmp_path / "nested")

    a, b = DXQCalibrator.from_checkpoint(flat_path), DXQCalibrator.from_checkpoint(ckpt)
    assert a.settings == b.settings
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))

    released = export_release_checkpoint(flat_path, tmp_path / "release.ckpt", {"pose_prior_strength": 0.2})
    hp = released["hyper_parameters"]
    assert hp["pose_layer"]["prior_strength"] == 0.2 and hp["network"] == nested["hyper_parameters"]["network"]

    argv = ["fit", "--config", str(cfg), "--trainer.default_root_dir", str(tmp_path / "tune"),
            "--trainer.max_steps", "1", "--model.init_from", str(flat_path)]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
