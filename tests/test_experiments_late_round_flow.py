"""`experiments/late_round_flow.py`: its last round is the calibrator's, its exact row exact, its shuffle a shuffle."""

from __future__ import annotations

import torch
from cli_helpers import EXPERIMENTS, load_experiment

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.training.module import DXQNetModule


def test_late_round_rows_recompute_the_last_round_and_the_true_flow_is_exact(monkeypatch):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))  # it draws its scenes with random_rigs.py
    late = load_experiment("late_round_flow")
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2, pose_prior_strength=0.5)).eval()
    calibrator = module.calibrator.with_settings(refinement_rounds=2)
    scenes = SyntheticScenes(3, seed=5, image_size=(64, 208), scan="fov")
    dataset = CalibrationDataset(scenes, image_size=(64, 208), split="test", seed=1, max_points=1500)
    batch = collate_calibration([dataset[i] for i in range(3)])
    rows, stats = late.late_round_rows(calibrator, batch, torch.Generator().manual_seed(0))

    assert list(rows)[:3] == ["start", "round 1", "round 2"]
    # the last round rebuilt from round 1's estimate is the calibrator's round 2
    assert torch.allclose(rows["last round, recomputed"], rows["round 2"], atol=1e-4)
    # the true flow without the prior recovers the truth (rows: E_t cm, ..., E_r deg)
    assert rows["true flow, no prior"][:, 0].max() < 1e-2 and rows["true flow, no prior"][:, 4].max() < 1e-3
    # a fresh network's flow is not the truth: its last round stays off
    assert rows["last round, no prior"][:, 0].mean() > 0.1
    assert stats.shape == (3, 4) and (stats >= 0).all() and stats[:, 2:].sum() > 0
    for label in ("errors shuffled among points, no prior", "errors shuffled among points, the checkpoint's prior"):
        assert rows[label].shape == (3, 5) and torch.isfinite(rows[label]).all()
    # with the prior the shuffled errors' pose is pulled towards the round's start, so it differs
    assert not torch.allclose(
        rows["errors shuffled among points, no prior"], rows["errors shuffled among points, the checkpoint's prior"]
    )
