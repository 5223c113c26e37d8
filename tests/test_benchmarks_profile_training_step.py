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


def test_the_bf16_step_runs_under_autocast_and_moves_the_weights_as_the_float32_step_does():
    """``precision="bf16-mixed"`` changes the arithmetic (the weights move differently) but not the step:
    AdamW's first update has the float32 step's sign on almost every weight."""
    profile = load_benchmark("profile_training_step")
    dm = DXQDataModule(train=[SourceConfig(kind="synthetic", num_frames=2, seed=5, render_size=[64, 208], scan="fov")],
                       image_size=(64, 208), batch_size=2, max_points=1500)  # fmt: skip
    dm.setup("fit")
    deltas = {}
    for precision in ("32-true", "bf16-mixed"):
        torch.manual_seed(0)
        module = DXQNetModule.from_hparams(dict(size="small", iterations=2)).train()
        before = torch.cat([p.detach().flatten().clone() for p in module.parameters()])
        optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3, weight_decay=0.0)
        profile.timed_step(module, dm.dataset("train"), [0, 1], optimizer, precision)
        deltas[precision] = torch.cat([p.detach().flatten() for p in module.parameters()]) - before
    full, mixed = deltas["32-true"], deltas["bf16-mixed"]
    assert not torch.equal(full, mixed)  # autocast was on
    moved = (full.abs() > 1e-4) & (mixed.abs() > 1e-4)
    assert moved.float().mean() > 0.9
    assert (torch.sign(full[moved]) == torch.sign(mixed[moved])).float().mean() > 0.9
