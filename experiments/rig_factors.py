"""Which part of a rig does a checkpoint not generalise to? Randomize one factor at a time.

The same held-out scenes as ``experiments/random_rigs.py`` (street, seed 9300 by default: the tuning rigs)
drawn with only some of the rig's factors random (``SyntheticScenes(rig_factors=...)``): the camera
(field of view, aspect, principal point), the LiDAR model, the mount (lever arm, height, facing, tilt), each
alone, in pairs and all three; the factors not drawn are the KITTI-like rig's. Every row has the same
scenes and the same uniform ±10 cm / ±5 deg starts (test seed 7), so the rows differ only in the rig.

Prints one markdown table per checkpoint: E_t (cm) and E_r (deg) at the start, mean and median after
calibration, and the share of frames whose translation ended worse than it started.

    python experiments/rig_factors.py --ckpt checkpoints/dxq_small_anyrig.ckpt [--frames 32] [--seed 9300]
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time
from datetime import date
from pathlib import Path

import torch
from random_rigs import evaluate, group_row, held_out_scenes

from dxq_lightning.data.synthetic.random_rig import RIG_FACTORS


def factor_sets(names=RIG_FACTORS) -> list[tuple[str, ...]]:
    """Every non-empty subset of ``names``, one factor first, then pairs, then all; and ``()``: none drawn."""
    sets = [()]
    for k in range(1, len(names) + 1):
        sets += list(itertools.combinations(names, k))
    return sets


def summary_row(label: str, start: dict, final: dict) -> str:
    """One markdown row of the table from per-frame ``(E_t cm, E_r deg)`` at the start and after."""
    return group_row(label, sorted(final), start, final, translation_only=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, action="append", required=True, help="a checkpoint (repeat to compare)")
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--seed", type=int, default=9300, help="scene seed (9300: the tuning rigs)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    for path in args.ckpt:
        if not path.is_file():
            parser.error(f"--ckpt {path}: no such file")
    if args.frames < 1:
        parser.error("--frames must be >= 1")
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}")
    print(f"scenes: {args.frames} streets, seed {args.seed}; start uniform ±10 cm / ±5 deg per axis (test seed 7)")
    for path in args.ckpt:
        t0 = time.perf_counter()
        lines = ["| factors drawn | frames | E_t start | E_t mean | E_t median | E_r start | E_r mean | E_r median | "
                 "E_t worse than start |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for factors in factor_sets():
            # no factor drawn: the KITTI-like rig, rendered as the others are (at the same pixel budget)
            scenes = held_out_scenes(args.frames, args.seed, rig_factors=factors)
            start, final, _, _ = evaluate(path, scenes, None, args.batch_size, None)
            lines.append(summary_row(" + ".join(factors) or "none (the KITTI-like rig)", start, final))
        print(f"\n### {path} ({time.perf_counter() - t0:.0f} s)\n")
        print("\n".join(lines))


if __name__ == "__main__":
    main()
