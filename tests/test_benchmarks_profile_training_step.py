"""`benchmarks/profile_training_step.py`: the step it times is a whole training step, phase by phase."""

from __future__ import annotations

import torch
from cli_helpers import load_benchmark

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.training.module import DXQNetModule


def test_timed_step_runs_every_phase_and_updates_the_weights():
    profile = load_benchmark("profile_training_step")
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2)).train()
    dm = DXQDataModule(train=[SourceConfig(kind="synthetic", num_frames=2, seed=5, render_size=[64, 208], scan="fov")],
                       image_size=(64, 208), batch_size=2, max_points=1500)  # fmt: skip
    dm.setup("fit")
    before = [p.detach().clone() for p in module.parameters()]
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)
    times = profile.timed_step(module, dm.dataset("train"), [0, 1], optimizer)
    assert list(times) == list(profile.PHASES) and all(t >= 0 for t in times.values())
    changed = [not torch.equal(a, b.detach()) for a, b in zip(before, module.parameters())]
    assert sum(changed) > 0.9 * len(changed)  # the optimiser stepped almost every tensor: a whole step
    assert all(p.grad is None for p in module.parameters())  # and left no gradient for the next step
