"""`experiments/image_swap_control.py`: the own-image condition is the module's normal gated path."""

from __future__ import annotations

import pytest
import torch
from cli_helpers import load_experiment

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import collate_calibration, render_batch_targets
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import calibration_error
from dxq_lightning.training.module import DXQNetModule


def synthetic_samples(n: int) -> list[dict]:
    """``n`` fixed test samples of small synthetic scenes (64 x 208)."""
    dm = DXQDataModule(
        test=[SourceConfig(kind="synthetic", num_frames=n, seed=5, render_size=[64, 208], scan="fov")],
        image_size=(64, 208),
        batch_size=2,
        max_points=1500,
    )
    dm.setup("test")
    return [dm.dataset("test")[i] for i in range(n)]


def test_control_conditions_use_the_modules_own_path():
    control = load_experiment("image_swap_control")
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2)).eval()
    samples = synthetic_samples(3)

    calibrator = module.calibrator
    own = control.run_condition(calibrator, samples, 0, batch_size=2)
    with torch.no_grad():
        batch = render_batch_targets(collate_calibration(samples))
        T_pred = module.predict_step(batch, 0)["T_pred"]
    reference = calibration_error(T_pred.double(), batch["T_gt"].double())
    for key in control.COLUMNS:
        assert own[key] == pytest.approx(reference[key].mean().item(), rel=1e-5, abs=1e-6)
    # a shift by the set size is the own image again; a shift by one is not
    assert control.run_condition(calibrator, samples, 3, batch_size=3) == pytest.approx(own, rel=1e-5, abs=1e-6)
    swapped = control.run_condition(calibrator, samples, 1, batch_size=2)
    assert swapped["flow_u"] != pytest.approx(own["flow_u"], rel=1e-6)


def test_another_frames_image_never_comes_from_the_same_frame_of_a_repeated_set():
    from dxq_lightning.data.sources import RepeatFrames

    class Source(list):
        @property
        def frame_ids(self):
            return [f"f{i}" for i in range(len(self))]

    control = load_experiment("image_swap_control")
    for frames, times in ((7, 3), (2, 3), (14, 3), (5, 1)):
        ids = RepeatFrames(Source(range(frames)), times).frame_ids  # "<id>#<k>", k repeats in a row
        n = len(ids)
        shift = control.another_frame_shift(n)
        assert all(ids[i].split("#")[0] != ids[(i + shift) % n].split("#")[0] for i in range(n)), (frames, times)
