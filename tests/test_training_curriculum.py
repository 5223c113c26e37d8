"""PerturbationSchedule: training perturbations widen from an easy range to the configured one."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import matrix_to_euler
from dxq_lightning.training.curriculum import PerturbationSchedule, interpolate_ranges
from dxq_lightning.training.module import DXQNetModule


def test_interpolation_is_linear_per_axis_and_clipped():
    assert interpolate_ranges((0.0, 1.0, 2.0), (1.0, 1.0, 4.0), 0.25) == (0.25, 1.0, 2.5)
    assert interpolate_ranges((0.0, 0.0, 0.0), (1.0, 2.0, 3.0), 7.0) == (1.0, 2.0, 3.0)
    assert interpolate_ranges((0.5, 0.5, 0.5), (1.0, 2.0, 3.0), -1.0) == (0.5, 0.5, 0.5)


class _Recorder(L.Callback):
    """Each step's largest perturbation angle in the batch, and the range then in force."""

    def __init__(self, schedule: PerturbationSchedule):
        self.schedule, self.rows = schedule, []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        angles = torch.rad2deg(matrix_to_euler(batch["dT"][:, :3, :3].double())).abs()
        self.rows.append((trainer.global_step, angles, self.schedule.ranges_at(trainer.global_step)[1]))


def test_a_fit_draws_each_batch_within_the_range_of_its_step(tmp_path):
    src = SourceConfig(kind="synthetic", num_frames=2, seed=4, render_size=[64, 208])
    dm = DXQDataModule(
        train=src, image_size=(64, 208), batch_size=2, num_workers=0, max_points=1500,
        max_rotation_deg=[4.0, 5.0, 6.0], max_translation=0.1,
    )  # fmt: skip
    schedule = PerturbationSchedule(start_max_translation=0.0, start_max_rotation_deg=0.2, ramp_steps=4)
    recorder = _Recorder(schedule)
    torch.manual_seed(0)
    # encoder-only steps: cheap, and the schedule does not care what trains
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2, panel_every_n_steps=0, feature_warmup_steps=100))
    trainer = L.Trainer(
        accelerator="cpu", max_steps=10, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, limit_val_batches=0, default_root_dir=str(tmp_path),
        callbacks=[schedule, recorder],
    )  # fmt: skip
    trainer.fit(module, datamodule=dm)
    assert len(recorder.rows) == 10
    first_step, first_angles, first_range = recorder.rows[0]
    assert first_step == 0 and first_range == (0.2, 0.2, 0.2)
    assert (first_angles <= 0.2 + 1e-6).all()  # drawn from the start range
    for _, angles, limit in recorder.rows:  # the range only widens, so an earlier draw stays inside
        assert (angles <= torch.tensor(limit, dtype=angles.dtype) + 1e-6).all()
    late = torch.cat([a for step, a, _ in recorder.rows if step >= 6])
    assert late.max() > 1.0  # after the ramp the full +-4/5/6 deg range is in use
    assert dm.dataset("train").max_rotation_deg == (4.0, 5.0, 6.0)


def test_bad_schedules_name_the_argument():
    with pytest.raises(ValueError, match="ramp_steps"):
        PerturbationSchedule(ramp_steps=0)
    with pytest.raises(ValueError, match="start_max_rotation_deg"):
        PerturbationSchedule(start_max_rotation_deg=[1, 2])
