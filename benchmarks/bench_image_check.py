"""The image-swap check with one pass against the check with every refinement pass, in one run on real frames.

``dxq calibrate`` runs the image-swap check (``dxq_lightning.calibration.image_check``) on up to 16 frames:
each frame again with another frame's camera image, the change of the estimate compared with the
correction itself. This script runs both forms of the check on the same frames and starts:

- **all passes**: the frame's own estimate after every refinement pass against all passes with the
  swapped image (the check before 2026-12-24);
- **first pass**: the own estimate after the first pass against one pass with the swapped image (what
  ``dxq calibrate`` runs now: a quarter of the network passes at four refinement passes).

For every data set it prints the median correction, the median change and their ratio (the check fails
below 0.5) for rotation and translation, the verdict and the seconds of the swapped passes. The frames are
read as ``dxq calibrate`` reads them, at the checkpoint's image size, from the truth moved by ``--perturb``.

    python benchmarks/bench_image_check.py --ckpt checkpoints/dxq_small_anyrig.ckpt \\
        [--data ../shared/data/kitti_raw ../shared/data/kitti_object ../shared/data/kitti360] [--frames 16]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import date
from pathlib import Path

import torch

from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.estimate import prepare_sample, run_batch
from dxq_lightning.calibration.image_check import compare_estimates, swapped_samples
from dxq_lightning.calibration.methods import network_image_size
from dxq_lightning.calibration.pipeline import CalibrateOptions, StartPolicy, open_source, select_frames
from dxq_lightning.data.errors import DataError
from dxq_lightning.model import DXQCalibrator
from dxq_lightning.model.checkpoint import read_checkpoint


def estimates(calibrator: DXQCalibrator, samples: list[dict], batch_size: int) -> tuple[list, list, float]:
    """Every sample's estimate after the first pass and after all passes, and the seconds it took."""
    first, last = [], []
    clock = time.perf_counter()
    for k in range(0, len(samples), batch_size):
        out = run_batch(calibrator, samples[k : k + batch_size])
        first += list(out.rounds[0].double().cpu().numpy())
        last += list(out.T_pred.double().cpu().numpy())
    return first, last, time.perf_counter() - clock


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, required=True, help="a DXQ-Net checkpoint")
    parser.add_argument("--data", nargs="+", default=["../shared/data/kitti_raw", "../shared/data/kitti_object",
                                                       "../shared/data/kitti360"], help="frames in a KITTI layout")
    parser.add_argument("--frames", type=int, default=16, help="frames per data set (dxq calibrate's default)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--perturb", type=float, nargs=6, default=(0.05, -0.04, 0.03, 2.0, -1.5, 1.0),
                        metavar=("TX", "TY", "TZ", "ROLL", "PITCH", "YAW"), help="metres and degrees")  # fmt: skip
    args = parser.parse_args(argv)
    if not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    if args.frames < 2 or args.batch_size < 1:
        parser.error("--frames must be >= 2 and --batch-size >= 1")
    torch.set_num_threads(args.threads)
    checkpoint = read_checkpoint(args.ckpt)
    calibrator = DXQCalibrator.from_checkpoint_dict(checkpoint, args.ckpt)
    one_pass = calibrator.with_settings(refinement_rounds=1)
    print(f"checkpoint: {args.ckpt} ({calibrator.settings.refinement_rounds} passes); start: the truth moved by "
          f"{list(args.perturb)} (m, deg)")  # fmt: skip
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, threads "
          f"{torch.get_num_threads()}, {date.today()}\n")  # fmt: skip
    print("| data | frames | check | rotation: correction, change, ratio | translation: correction, change, ratio "
          "| verdict | swapped passes (s) |")
    print("|---|---:|---|---|---|---|---:|")
    for data in args.data:
        options = CalibrateOptions(data=data, out=".", ckpt=str(args.ckpt), perturb=list(args.perturb))
        try:
            source, kind, camera = open_source(options)
        except (CalibrateError, DataError, ValueError) as err:
            parser.error(str(err))
        indices = select_frames(len(source), args.frames)
        size = network_image_size(options, calibrator, checkpoint, source, indices)
        start = StartPolicy.from_options(options, kind, camera).start
        samples = [prepare_sample(source, i, start, size, options.min_points, options.max_points)[0] for i in indices]
        samples = [s for s in samples if s is not None]
        T_start = [s["T_init"].double().numpy() for s in samples]
        own_first, own_last, _ = estimates(calibrator, samples, args.batch_size)
        swapped = swapped_samples(samples)
        _, swapped_last, all_seconds = estimates(calibrator, swapped, args.batch_size)
        swapped_first, _, first_seconds = estimates(one_pass, swapped, args.batch_size)
        for name, own, other, seconds in (("all passes", own_last, swapped_last, all_seconds),
                                          ("first pass", own_first, swapped_first, first_seconds)):  # fmt: skip
            check = compare_estimates(T_start, own, other)
            rot = check.rotation_change_deg / max(check.rotation_correction_deg, 1e-9)
            trans = check.translation_change_cm / max(check.translation_correction_cm, 1e-9)
            verdict = {True: "passed", False: "FAILED", None: "no verdict"}[check.passed]
            print(f"| {Path(data).name} | {len(samples)} | {name} | {check.rotation_correction_deg:.2f} deg, "
                  f"{check.rotation_change_deg:.2f}, {rot:.2f} | {check.translation_correction_cm:.2f} cm, "
                  f"{check.translation_change_cm:.2f}, {trans:.2f} | {verdict} | {seconds:.1f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
