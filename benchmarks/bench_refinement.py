"""The calibrator's refinement passes with the first pass's RGB features reused, against encoding the
camera image again in every pass, in one run on real frames.

Only the depth image changes between the passes of :meth:`DXQCalibrator.refine` (it is re-rendered
through each pass's estimate), so the RGB encoder's output of the first pass serves them all. Both paths
are the public ``refine(..., rgb_features=...)``: ``None`` encodes the image again. The frames are the
KITTI raw sample frames read as ``dxq calibrate`` reads them, at the checkpoint's image size, started
from the ground truth moved by ``--perturb``; the two paths are timed interleaved over ``--repeats``
and the medians compared. The estimates must be bit-identical (the script says so or exits 1).

    python benchmarks/bench_refinement.py --ckpt checkpoints/dxq_small_anyrig.ckpt \
        [--data ../shared/data/kitti_raw] [--frames 8] [--repeats 3] [--threads 2] [--image-size H W]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from datetime import date
from pathlib import Path

import torch

from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.estimate import prepare_sample
from dxq_lightning.calibration.methods import network_image_size
from dxq_lightning.calibration.pipeline import CalibrateOptions, StartPolicy, open_source, select_frames
from dxq_lightning.data.dataset import collate_calibration
from dxq_lightning.data.errors import DataError
from dxq_lightning.model import DXQCalibrator
from dxq_lightning.model.checkpoint import read_checkpoint


def timed_refinement(calibrator: DXQCalibrator, batch: dict, reuse: bool) -> tuple[float, torch.Tensor]:
    """Seconds of rounds 2..N of one batch and their estimate ``(B, 4, 4)``; round 1 is not timed."""
    image, points, K, T_init, mask = (batch[k] for k in ("image", "points", "K", "T_init", "point_mask"))
    intensity = batch["intensity"] if calibrator.lidar_intensity else None
    with torch.no_grad():
        targets = calibrator.render(points, K, T_init, tuple(image.shape[-2:]), mask, intensity)
        flow, sigma, features = calibrator.predict(image, calibrator.lidar_input(targets), return_features=True)
        T_pred, diagnostics, _ = calibrator.solve_from_maps(points, K, T_init, targets, flow, sigma)
        clock = time.perf_counter()
        reused = features[1] if reuse else None
        T_pred, _, _ = calibrator.refine(image, points, K, T_pred, diagnostics, mask, reused, intensity=intensity)
    return time.perf_counter() - clock, T_pred


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, required=True, help="a DXQ-Net checkpoint")
    parser.add_argument("--data", default="../shared/data/kitti_raw", help="frames in a KITTI layout")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"),
                        help="network input size (default: as dxq calibrate chooses it for the checkpoint)")
    parser.add_argument("--perturb", type=float, nargs=6, default=(0.05, -0.04, 0.03, 2.0, -1.5, 1.0),
                        metavar=("TX", "TY", "TZ", "ROLL", "PITCH", "YAW"), help="metres and degrees")  # fmt: skip
    args = parser.parse_args(argv)
    if not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    if args.frames < 1 or args.repeats < 1 or args.batch_size < 1:
        parser.error("--frames, --repeats and --batch-size must be >= 1")
    torch.set_num_threads(args.threads)
    checkpoint = read_checkpoint(args.ckpt)
    calibrator = DXQCalibrator.from_checkpoint_dict(checkpoint, args.ckpt)
    if calibrator.settings.refinement_rounds < 2:
        parser.error(f"--ckpt {args.ckpt}: refinement_rounds is {calibrator.settings.refinement_rounds}, nothing to reuse")
    options = CalibrateOptions(data=args.data, out=".", ckpt=str(args.ckpt), image_size=args.image_size,
                               perturb=list(args.perturb))  # fmt: skip
    try:
        source, kind, camera = open_source(options)
    except (CalibrateError, DataError, ValueError) as err:  # the calibrate pipeline's messages name the folder
        parser.error(str(err))
    indices = select_frames(len(source), args.frames)
    size = network_image_size(options, calibrator, checkpoint, source, indices)
    start = StartPolicy.from_options(options, kind, camera).start  # as dxq calibrate --perturb starts
    samples = [prepare_sample(source, i, start, size, options.min_points, options.max_points)[0] for i in indices]
    samples = [s for s in samples if s is not None]
    if not samples:
        parser.error(f"--data {args.data}: no frame has enough points in view")
    batches = [collate_calibration(samples[k : k + args.batch_size]) for k in range(0, len(samples), args.batch_size)]

    seconds: dict[bool, list[float]] = {True: [], False: []}
    identical = True
    timed_refinement(calibrator, batches[0], True)  # warm-up (oneDNN primitives, allocator)
    for r in range(args.repeats):
        estimates: dict[bool, list[torch.Tensor]] = {}
        for reuse in (True, False) if r % 2 == 0 else (False, True):
            timed = [timed_refinement(calibrator, batch, reuse) for batch in batches]
            seconds[reuse].append(sum(dt for dt, _ in timed))
            estimates[reuse] = [T for _, T in timed]
        identical &= all(torch.equal(a, b) for a, b in zip(estimates[True], estimates[False]))
    reused, again = statistics.median(seconds[True]), statistics.median(seconds[False])
    passes = calibrator.settings.refinement_rounds - 1
    print(f"checkpoint: {args.ckpt}; {len(samples)} frames of {args.data} at {size[0]} x {size[1]}, batch "
          f"{args.batch_size}, {passes} refinement passes")  # fmt: skip
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, threads "
          f"{torch.get_num_threads()}, load average {os.getloadavg()[0]:.2f}, {date.today()}")  # fmt: skip
    print(f"median of {args.repeats} interleaved repeats (after a warm-up batch)\n")
    print("| refinement passes | s | ratio |")
    print("|---|---:|---:|")
    print(f"| image encoded again in every pass | {again:.2f} | 1.00 |")
    print(f"| RGB features of the first pass reused | {reused:.2f} | {reused / again:.2f} |")
    print(f"\nestimates bit-identical: {'yes' if identical else 'NO'}")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
