"""One prepared GPU run of a few minutes: the paper-size DXQ-Net on synthetic scenes with AMP.

For a GPU that is available for a short time: one command that generates its scenes with
every CPU core, trains from scratch under a wall-clock limit, and prints the throughput, the
peak memory and the learning curve. Nothing depends on it; the tests run it on the CPU, tiny.

    python benchmarks/gpu_smoke.py --out runs/gpu_smoke                      # CUDA, paper size, 16-mixed
    python benchmarks/gpu_smoke.py --out runs/gpu_smoke --devices 2          # + DDP on two GPUs
    python benchmarks/gpu_smoke.py --accelerator cpu --size small --precision 32-true \\
        --image-size 64 208 --frames 4 --val-frames 2 --steps 4 --iterations 2 --out runs/gpu_smoke_cpu

Prints: the device, the precision, steps done, seconds per step and samples per second (steps
after the first ``--warmup`` ones, which include cuDNN's autotuning and the allocator's growth),
the peak GPU memory (``torch.cuda.max_memory_allocated``), and the training loss / flow EPE and
the validation E_t / E_r as they went (the CSV log is under ``--out``).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.loggers import CSVLogger

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.training import DXQNetModule


class StepTimer(L.Callback):
    """Wall time of every training step (synchronised on CUDA, so a step's kernels count)."""

    def __init__(self) -> None:
        self.seconds: list[float] = []
        self._start = 0.0

    def _sync(self, pl_module) -> None:
        if pl_module.device.type == "cuda":
            torch.cuda.synchronize(pl_module.device)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._sync(pl_module)
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._sync(pl_module)
        self.seconds.append(time.perf_counter() - self._start)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for the scenes and the CSV log")
    p.add_argument("--accelerator", default="gpu")
    p.add_argument("--devices", type=int, default=1)
    p.add_argument("--precision", default="16-mixed", help="16-mixed, bf16-mixed or 32-true")
    p.add_argument("--size", default="paper", choices=("paper", "small"))
    p.add_argument("--iterations", type=int, default=12)
    p.add_argument("--image-size", type=int, nargs=2, default=(256, 832), metavar=("H", "W"))
    p.add_argument("--batch-size", type=int, default=8, help="per device (the paper: 4 GPUs x 8)")
    p.add_argument("--frames", type=int, default=512, help="training scenes")
    p.add_argument("--val-frames", type=int, default=16)
    p.add_argument("--minutes", type=float, default=6.0, help="wall-clock limit of the training")
    p.add_argument("--steps", type=int, default=100_000, help="step limit (the minutes usually stop it)")
    p.add_argument("--val-every", type=int, default=200, help="validate every N steps")
    p.add_argument("--warmup", type=int, default=5, help="first steps left out of the throughput")
    p.add_argument("--lr", type=float, default=2e-4)
    args = p.parse_args(argv)
    if args.minutes <= 0 or args.steps < 1 or args.frames < 1 or args.val_frames < 1:
        p.error("--minutes, --steps, --frames and --val-frames must be positive")
    if args.batch_size > args.frames:
        p.error(f"--batch-size {args.batch_size} exceeds --frames {args.frames}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    size = tuple(args.image_size)
    workers = max(1, (os.cpu_count() or 2) - 1)

    def scenes(name: str, frames: int, seed: int) -> SourceConfig:
        # the data module writes the cache once, on all but one core, and reuses it (its COMPLETE marker)
        return SourceConfig(
            kind="synthetic", root=str(args.out / name), num_frames=frames, seed=seed, render_size=list(size),
            scan="fov", rig_rotation_deg=3.0, workers=workers,
        )  # fmt: skip

    data = DXQDataModule(
        train=scenes("train", args.frames, 100), val=scenes("val", args.val_frames, 200), image_size=size, batch_size=args.batch_size,
        num_workers=min(workers, 8), max_rotation_deg=5.0, max_translation=0.10,
    )  # fmt: skip
    L.seed_everything(0, workers=True)
    module = DXQNetModule.from_hparams(dict(
        size=args.size, iterations=args.iterations, depth_dilation=3, feature_loss_weight=0.5,
        pose_prior_strength=0.1, lr=args.lr, panel_every_n_steps=0,
    ))  # fmt: skip
    timer = StepTimer()
    logger = CSVLogger(str(args.out), name="csv")
    steps_per_epoch = max(1, args.frames // (args.batch_size * args.devices))
    trainer = L.Trainer(
        accelerator=args.accelerator, devices=args.devices, precision=args.precision,
        strategy="ddp" if args.devices > 1 else "auto", max_steps=args.steps,
        max_time={"minutes": args.minutes}, val_check_interval=min(args.val_every, steps_per_epoch),
        check_val_every_n_epoch=None, logger=logger, log_every_n_steps=max(1, args.val_every // 10),
        enable_checkpointing=False, enable_progress_bar=False, callbacks=[timer],
    )  # fmt: skip
    trainer.fit(module, datamodule=data)
    if trainer.global_rank == 0:
        report(args, trainer, timer, Path(logger.log_dir) / "metrics.csv")
    return 0


def report(args, trainer, timer: StepTimer, metrics: Path) -> None:
    on_gpu = torch.cuda.is_available() and args.accelerator != "cpu"
    device = torch.cuda.get_device_name() if on_gpu else "CPU"
    timed = timer.seconds[args.warmup :] or timer.seconds
    per_step = sum(timed) / max(len(timed), 1)
    print(f"device: {device} x {args.devices}, precision {args.precision}, model {args.size}, "
          f"{args.iterations} iterations, {args.image_size[0]} x {args.image_size[1]}, batch {args.batch_size}/device")  # fmt: skip
    print(f"steps: {trainer.global_step} in {sum(timer.seconds):.0f} s; {per_step:.3f} s/step over {len(timed)} "
          f"steps = {args.batch_size * args.devices / per_step:.1f} samples/s")  # fmt: skip
    if on_gpu:
        print(f"peak GPU memory (rank 0): {torch.cuda.max_memory_allocated() / 1024**3:.2f} GiB")
    rows = list(csv.DictReader(metrics.open())) if metrics.is_file() else []
    print("\n| step | train_loss | train_epe | val_E_t_mean (cm) | val_E_r_mean (deg) |\n|---:|---:|---:|---:|---:|")
    for row in rows:
        values = [row.get(k) or "" for k in ("train_loss", "train_epe", "val_E_t_mean", "val_E_r_mean")]
        if any(values):
            print("| " + " | ".join([row["step"]] + [f"{float(v):.3f}" if v else "" for v in values]) + " |")


if __name__ == "__main__":
    raise SystemExit(main())
