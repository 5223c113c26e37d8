"""`experiments/pose_layer_oracle.py`: its network rows are `dxq test`'s path, its oracle rows are exact."""

from __future__ import annotations

import pytest
import torch
from cli_helpers import load_experiment

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import collate_calibration, render_batch_targets
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import calibration_error
from dxq_lightning.training.module import DXQNetModule


def _batch(module: DXQNetModule, n: int = 3) -> dict:
    dm = DXQDataModule(
        test=[SourceConfig(kind="synthetic", num_frames=n, seed=5, render_size=[64, 208], scan="fov")],
        image_size=(64, 208),
        batch_size=n,
        max_points=1500,
    )
    dm.setup("test")
    samples = [dm.dataset("test")[i] for i in range(n)]
    return render_batch_targets(collate_calibration(samples))


def test_network_row_is_the_modules_gated_solve_and_exact_flow_is_recovered():
    oracle = load_experiment("pose_layer_oracle")
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2, pose_prior_strength=0.5, gn_iterations=8)).eval()
    batch = _batch(module)
    errors, initial = oracle.run_oracle(
        [batch], module.calibrator, (0.0,), (0.0, 0.5), module.pose_layer.iterations, torch.Generator().manual_seed(0)
    )
    with torch.no_grad():
        T_pred = module.predict_step(batch, 0)["T_pred"]
    reference = calibration_error(T_pred.double(), batch["T_gt"].double())
    network = errors[("network flow (gated, as dxq test)", 0.5)]
    for key in ("E_t", "E_r", "E_yaw"):
        assert oracle.mean_error(network, key) == pytest.approx(
            reference[key].mean().item(), rel=1e-5, abs=1e-6
        )

    # exact correspondences without a prior give the true extrinsic; with it, a pull towards T_init
    exact = errors[("ground truth + Laplace noise b = 0 px", 0.0)]
    assert oracle.mean_error(exact, "E_t") < 1e-3 and oracle.mean_error(exact, "E_r") < 1e-4
    pulled = errors[("ground truth + Laplace noise b = 0 px", 0.5)]
    assert (
        0.05 * oracle.mean_error(initial, "E_t")
        < oracle.mean_error(pulled, "E_t")
        < oracle.mean_error(initial, "E_t")
    )

    # the shuffled row keeps each frame's error vectors, only their assignment to points changes
    sets = oracle.correspondence_sets(batch, (), torch.Generator().manual_seed(1), module.calibrator)
    visible = batch["targets"].visible
    uv_gt = batch["targets"].uv_gt
    own = sets["network flow (gated, as dxq test)"][0] - uv_gt
    shuffled = sets["ground truth + network errors shuffled among points (gated)"][0] - uv_gt
    for i in range(own.shape[0]):
        a, b = own[i][visible[i]], shuffled[i][visible[i]]
        assert not torch.allclose(a, b)
        assert torch.allclose(a[:, 0].sort().values, b[:, 0].sort().values, atol=1e-5)
