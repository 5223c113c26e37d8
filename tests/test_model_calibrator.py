"""``DXQCalibrator``: the inference pipeline as one plain module, loaded from a ``.ckpt`` without Lightning."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest
import torch
from cli_helpers import synthetic_data, tiny_config, write_config

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error, render_calibration_targets
from dxq_lightning.model import CalibratorSettings, DXQCalibrator, DXQNet

SETTINGS = {"pose_prior_strength": 0.3, "inference_weighting": "weighted", "gn_iterations": 6}


@pytest.fixture(scope="module")
def frames():
    scenes = SyntheticScenes(2, seed=5, image_size=(64, 208), scan="fov")
    ds = CalibrationDataset(scenes, image_size=(64, 208), split="test", seed=1, max_points=3000)
    return collate_calibration([ds[0], ds[1]])


def _save_like_lightning(module, path):
    import lightning

    checkpoint = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}
    torch.save({**checkpoint, "pytorch-lightning_version": lightning.__version__}, path)
    return path


def test_from_checkpoint_gives_the_numbers_of_dxq_test(tmp_path):
    """The same random-weight checkpoint through ``dxq test`` (Trainer, datamodule) and the calibrator."""
    from dxq_lightning.cli import main
    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.data.sources import SourceConfig
    from dxq_lightning.training.module import DXQNetModule

    data = synthetic_data(num_train=2, num_eval=3)
    config = tiny_config(tmp_path / "run", data, extra_model=SETTINGS)
    torch.manual_seed(0)
    module = DXQNetModule(**config["model"])
    ckpt = _save_like_lightning(module, tmp_path / "random.ckpt")
    cfg = write_config(tmp_path / "tiny.yaml", config)
    assert main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt)]) == 0
    rows = list(csv.DictReader(next((tmp_path / "run").rglob("test_frames.csv")).open()))

    calibrator = DXQCalibrator.from_checkpoint(ckpt)
    assert calibrator.settings.inference_weighting == "weighted"
    assert calibrator.pose_layer.prior_strength == 0.3 and calibrator.pose_layer.iterations == 6
    dm = DXQDataModule(
        test=SourceConfig(**data["test"]), image_size=tuple(config["data"]["image_size"]), batch_size=3,
        max_points=config["data"]["max_points"],
    )  # fmt: skip
    dm.setup("test")
    batch = collate_calibration([dm.dataset("test")[i] for i in range(3)])
    result = calibrator.calibrate_batch(batch)
    errors = calibration_error(result.T_pred.double(), batch["T_gt"].double())
    assert [int(r["index"]) for r in rows] == batch["index"].tolist()
    for key in ("E_t", "E_r", "E_yaw"):
        expected = [float(r[f"calibrated_{key}"]) for r in rows]
        assert errors[key].tolist() == pytest.approx(expected, rel=1e-4, abs=1e-5), key
    assert result.diagnostics["rms_px"].tolist() == pytest.approx([float(r["rms_px"]) for r in rows], rel=1e-4)


def test_exact_correspondences_recover_the_true_extrinsic(frames):
    """Ground-truth flow (p~ + F_gt = uv_gt) through every solver setting gives T_gt."""
    b = frames
    H, W = b["image"].shape[-2:]
    t = render_calibration_targets(
        b["points"].float(), b["K"].float(), b["T_gt"].float(), b["T_init"].float(), H, W, point_mask=b["point_mask"]
    )
    sigma = torch.rand(t.uv_gt.shape, generator=torch.Generator().manual_seed(0)) + 0.5
    initial = calibration_error(b["T_init"].double(), b["T_gt"].double())
    assert initial["E_r"].min() > 0.1
    net = DXQNet(size="small", iterations=1)
    for settings, mode in (
        ({}, "gated"),
        ({}, "weighted"),
        ({"gate_per_axis": True}, "gated"),
        ({"inference_weighting": "weighted"}, "gated"),
        ({"uncertainty": "none"}, "gated"),
        ({"pose_solver": "epnp_ransac"}, "gated"),
    ):
        calibrator = DXQCalibrator(net, **settings)
        T_pred, diagnostics, weights = calibrator.solve(
            b["points"], b["K"], b["T_init"], t.uv_gt, sigma, t.visible, mode=mode
        )
        err = calibration_error(T_pred.double(), b["T_gt"].double())
        assert diagnostics["ok"].all(), settings
        assert err["E_r"].max() < 1e-3 and err["E_t"].max() < 1e-2, settings
        assert (weights[~t.visible] == 0).all()


def test_the_gate_keeps_the_more_certain_half(frames):
    calibrator = DXQCalibrator(DXQNet(size="small", iterations=1))
    visible = torch.ones(1, 10, dtype=torch.bool)
    sigma = torch.arange(1.0, 11.0).view(1, 10, 1).expand(1, 10, 2)
    kept = calibrator.kept_points(sigma, visible)
    assert kept[0].tolist() == [True] * 5 + [False] * 5  # ranks 0..4 of 9 are below 0.5
    weights = calibrator.point_weights(sigma, visible, mode="gated")
    assert torch.equal(weights > 0, kept)
    weighted = DXQCalibrator(calibrator.net, inference_weighting="weighted").point_weights(sigma, visible)
    ratio = weighted[0, 0, 0] / weighted[0, 9, 0]
    assert ratio.item() == pytest.approx(100.0, rel=1e-5)  # 1 / sigma^2 with sigma 1 and 10


def _oracle_rounds(frames, rounds):
    """Two manual rounds: the calibrator from ``T_init``, then again from its own estimate."""
    torch.manual_seed(0)
    net = DXQNet(size="small", iterations=2).eval()
    b = frames
    args = (b["image"], b["points"], b["K"])
    with torch.no_grad():
        result = DXQCalibrator(net, refinement_rounds=rounds)(*args, b["T_init"], b["point_mask"])
        one = DXQCalibrator(net)(*args, b["T_init"], b["point_mask"])
        again = DXQCalibrator(net)(*args, one.T_pred, b["point_mask"])
    return result, one, again


def test_two_refinement_rounds_are_two_manual_rounds(frames):
    result, one, again = _oracle_rounds(frames, 2)
    assert len(result.rounds) == 2
    assert torch.equal(result.rounds[0], one.T_pred)
    assert torch.allclose(result.T_pred, again.T_pred, atol=1e-6)
    assert not torch.allclose(result.T_pred, one.T_pred, atol=1e-6)  # round 2 moved the estimate
    for key in ("rms_px", "effective_points"):
        assert torch.allclose(result.diagnostics[key], again.diagnostics[key], rtol=1e-5)
    # the per-point fields stay round 1's, at the pixels of the caller's T_init
    assert torch.equal(result.flow, one.flow) and torch.equal(result.uv_init, one.uv_init)


def test_settings_come_from_a_checkpoints_hparams_with_overrides():
    settings = CalibratorSettings.from_hparams(
        {"pose_solver": "epnp_ransac", "gate_threshold": 0.3, "lr": 1e-4}, refinement_rounds=3
    )
    assert (settings.pose_solver, settings.gate_threshold, settings.refinement_rounds) == ("epnp_ransac", 0.3, 3)
    assert settings.inference_weighting == "gated"  # a checkpoint that predates the option
    with pytest.raises(ValueError, match="unknown calibrator settings"):
        CalibratorSettings.from_hparams({}, gate=0.5)
    with pytest.raises(ValueError, match="refinement_rounds"):
        CalibratorSettings(refinement_rounds=0)


def test_a_checkpoint_whose_weights_do_not_fit_its_hparams_names_the_file(tmp_path):
    from dxq_lightning.training.module import DXQNetModule

    module = DXQNetModule.from_hparams(dict(size="small", iterations=1))
    hparams = {**dict(module.hparams), "size": "paper"}
    path = tmp_path / "mismatch.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": hparams}, path)
    with pytest.raises(ValueError, match="mismatch.ckpt.*do not fit"):
        DXQCalibrator.from_checkpoint(path)


def test_model_and_calibration_import_without_lightning():
    code = (
        "import sys\n"
        "import dxq_lightning.model, dxq_lightning.calibration\n"
        "from dxq_lightning.model import DXQCalibrator\n"
        "loaded = [m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning', 'lightning_fabric')]\n"
        "print(loaded)\n"
        "sys.exit(1 if loaded else 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
