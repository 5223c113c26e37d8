"""Where a training step's time goes: data loading, the renderer, the network, the pose layer, the loss,
the backward pass and the optimiser, at a checkpoint's training settings.

The step is the one :meth:`DXQNetModule.training_step` takes, cut at its phase boundaries and timed
phase by phase (``time.perf_counter``; on the CPU every torch call returns when its work is done):

- **data**: ``CalibrationDataset.__getitem__`` for the batch's frames (read from a synthetic cache
  written before the timing, as training reads ``runs/recipe/data``) and ``collate_calibration``;
- **targets**: ``render_batch_targets``, the depth image through ``T_init`` and the true flow;
- **forward**: the network (``iterations`` GRU steps, every flow and sigma map);
- **pose layer**: the batched Gauss-Newton solve of the last flow (``mode="weighted"``);
- **loss**: the sequence loss (flow + uncertainty) and the geodesic pose loss;
- **backward**: ``loss.backward()`` through all of the above;
- **optimizer**: AdamW's step and ``zero_grad``.

The first ``--skip`` steps (allocator and oneDNN warm-up) are dropped; the table gives each phase's
median over the others and its share of the summed medians. The network and loss settings are the
checkpoint's; inference-only settings of an exported file (``pose_layer.huber_delta``) are dropped, as
every recipe stage trains without them.

    python benchmarks/profile_training_step.py --ckpt checkpoints/dxq_small_anyrig.ckpt [--steps 8] [--threads 2] \
        [--precision bf16-mixed] [--supervised-iterations 0 2]   # all, then the last 2, interleaved
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import tempfile
import time
from datetime import date
from pathlib import Path

import torch

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import collate_calibration, render_batch_targets
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.model.checkpoint import read_checkpoint
from dxq_lightning.training.module import DXQNetModule

PHASES = ("data", "targets", "forward", "pose layer", "loss", "backward", "optimizer")


def timed_step(module: DXQNetModule, dataset, indices: list[int], optimizer, precision: str = "32-true") -> dict[str, float]:
    """One training step on ``dataset[indices]``; wall seconds per phase.

    ``precision="bf16-mixed"`` runs the forward, the pose layer and the loss under bfloat16 autocast and the
    backward outside it, as Lightning's ``trainer.precision: bf16-mixed`` does (the renderer, the correlation,
    the pose layer and the geodesic loss turn autocast off themselves).
    """
    times: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        times[name] = now - clock
        clock = now

    batch = collate_calibration([dataset[i] for i in indices])
    lap("data")
    batch = render_batch_targets(batch)
    t = batch["targets"]
    lap("targets")
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16-mixed"):
        flows, sigmas, features = module.net(
            batch["image"], module.calibrator.lidar_input(t), return_features=True,
            upsampled_iterations=module.loss_config.supervised_iterations,
        )  # fmt: skip
        lap("forward")
        T_pred = T_gt = None
        if module.loss_config.pose_loss:
            T_pred, _, _, _ = module.solve_pose(batch, flows[-1], sigmas[-1], mode="weighted")
            T_pred, T_gt = T_pred.double(), batch["T_gt"].double()
        lap("pose layer")
        trained_sigmas = None if module.calibrator.settings.uncertainty == "none" else sigmas
        loss, _ = module.criterion(flows, trained_sigmas, t.flow, t.mask, T_pred, T_gt, features)
        lap("loss")
    loss.backward()
    lap("backward")
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    lap("optimizer")
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, required=True, help="a DXQ-Net checkpoint: its training settings")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--skip", type=int, default=2, help="warm-up steps left out")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--image-size", type=int, nargs=2, default=(256, 832), metavar=("H", "W"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iterations", type=int, help="GRU iterations in training (default: the checkpoint's)")
    parser.add_argument("--supervised-iterations", type=int, nargs="+", metavar="K",
                        help="supervise only the last K iterations' upsampled flow (model.loss.supervised_iterations; "
                             "0: all). Several values run interleaved, step by step, each against the first")
    parser.add_argument("--precision", choices=("32-true", "bf16-mixed"), default="32-true",
                        help="as the trainer's precision setting (bf16-mixed: bfloat16 autocast for the network)")
    args = parser.parse_args()
    if not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    if args.steps <= args.skip:
        parser.error(f"--steps {args.steps}: must exceed --skip {args.skip}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    checkpoint = read_checkpoint(args.ckpt)
    hparams = checkpoint["hyper_parameters"]
    hparams["pose_layer"] = dict(hparams["pose_layer"], huber_delta=None)  # set at export, never in training
    if args.iterations:
        hparams["network"] = dict(hparams["network"], iterations=args.iterations)
    settings = args.supervised_iterations or [None]
    if any(k is not None and k < 0 for k in settings):
        parser.error(f"--supervised-iterations {settings}: each K must be >= 0 (0: all)")
    settings = [k or None for k in settings]
    module = DXQNetModule.from_hparams(hparams)
    module.load_state_dict(checkpoint["state_dict"], strict=False)
    module.train()
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-5)

    frames = args.batch_size * args.steps
    with tempfile.TemporaryDirectory() as cache:
        source = SourceConfig(kind="synthetic", num_frames=frames, seed=4242, render_size=list(args.image_size),
                              scan="fov", rig_rotation_deg=3.0, root=str(Path(cache) / "scenes"), workers=1)
        dm = DXQDataModule(train=[source], image_size=tuple(args.image_size), batch_size=args.batch_size)
        dm.setup("fit")
        dataset = dm.dataset("train")
        for i in range(len(dataset)):  # writes the cache: training reads scenes written before it
            dataset[i]
        rows: dict[int | None, list[dict[str, float]]] = {k: [] for k in settings}
        for s in range(args.steps):  # interleaved: every setting sees the machine of the same minutes
            indices = list(range(s * args.batch_size, (s + 1) * args.batch_size))
            for k in settings:
                module.loss_config = dataclasses.replace(module.loss_config, supervised_iterations=k)
                rows[k].append(timed_step(module, dataset, indices, optimizer, args.precision))
    net = hparams["network"]
    print(f"checkpoint: {args.ckpt} (size {net.get('size')}, {net.get('iterations')} GRU iterations in training, "
          f"precision {args.precision})")  # fmt: skip
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, threads "
          f"{torch.get_num_threads()}, load average {os.getloadavg()[0]:.2f}, {date.today()}")  # fmt: skip
    print(f"batch {args.batch_size} at {args.image_size[0]} x {args.image_size[1]}, median of "
          f"{args.steps - args.skip} steps (after {args.skip} warm-up)")  # fmt: skip
    reference = None
    for k in settings:
        medians = {p: statistics.median(r[p] for r in rows[k][args.skip :]) for p in PHASES}
        total = sum(medians.values())
        reference = reference or total
        label = "every iteration" if k is None else f"the last {k}"
        print(f"\nsupervised: {label} ({total / reference:.2f}x the first setting's step)\n")
        print("| phase | ms | share |")
        print("|---|---:|---:|")
        for p in PHASES:
            print(f"| {p} | {1000 * medians[p]:.0f} | {medians[p] / total:.0%} |")
        print(f"| **step** | **{1000 * total:.0f}** | |")


if __name__ == "__main__":
    main()
