"""The direct method (``--method mi``) over the whole start range: a distribution, not a few seeds.

For every data set, ``--starts`` perturbations ``dT`` are drawn uniformly per axis (+-10 cm, +-5 degrees,
the paper's range) from ``--seed``; every frame starts from ``T_gt @ inv(dT)`` and all frames are
calibrated jointly as one rig, as ``dxq calibrate --method mi`` does. Prints per data set the median,
90th percentile and worst rotation and translation error, the fraction of starts that end within
0.5 degree, and the time per calibration (wall and CPU); writes one CSV row per run.

    python benchmarks/direct_start_range.py --data-root DATA [--datasets kitti_raw kitti360 kitti_object]
        [--starts 30] [--seed 2] [--frames 20] [--csv direct_start_range.csv] [--threads 1]

``--frames N`` uses N frames spread evenly over the data set (all by default). Errors are the paper's,
in the LiDAR frame (x forward, y left, z up on KITTI): ``E_t`` in cm, ``E_r`` in degrees. Develop on one
seed and report another: the starts of different seeds do not overlap.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

from peer_table import DATASETS

COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")
GOAL_DEG = 0.5


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", default=os.environ.get("DXQ_DATA_ROOT"),
                   help="folder holding kitti_raw/, kitti360/, kitti_object/ (default: $DXQ_DATA_ROOT)")
    p.add_argument("--datasets", nargs="+", choices=("kitti_raw", "kitti360", "kitti_object"),
                   default=["kitti_raw", "kitti360", "kitti_object"])
    p.add_argument("--starts", type=int, default=30, help="random starts per data set")
    p.add_argument("--seed", type=int, default=2, help="seed of the starts")
    p.add_argument("--frames", type=int, default=0, help="frames per calibration, spread over the set (0: all)")
    p.add_argument("--estimate", choices=("all", "rotation"), default="all", help="the direct method's axes")
    p.add_argument("--csv", type=Path, default=Path("direct_start_range.csv"), help="one row per run")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    if not args.data_root or not Path(args.data_root).is_dir():
        p.error(f"--data-root {args.data_root!r}: not a folder (or set DXQ_DATA_ROOT)")
    if args.starts < 1 or args.frames < 0:
        p.error("--starts must be >= 1 and --frames >= 0")
    return args


def spread(count: int, available: int) -> list[int]:
    """``count`` indices spread evenly over ``range(available)`` (all of them when ``count`` is 0)."""
    if count <= 0 or count >= available:
        return list(range(available))
    step = (available - 1) / (count - 1) if count > 1 else 0.0
    return sorted({round(k * step) for k in range(count)})


def main() -> None:
    args = parse_args()
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(args.threads)
    import numpy as np  # after the thread caps
    import torch

    from dxq_lightning.calibration.direct import refine_extrinsic
    from dxq_lightning.data.sources import SourceConfig, build_source
    from dxq_lightning.geometry import calibration_error, sample_perturbation

    torch.set_num_threads(args.threads)
    print(f"direct method over the start range: {args.starts} starts per data set, seed {args.seed}, "
          f"uniform +-10 cm / +-5 deg per axis, --estimate {args.estimate}, {args.threads} thread(s)\n")  # fmt: skip
    rows = []
    summaries = []
    for name in args.datasets:
        title, spec = DATASETS[name]
        source = build_source(SourceConfig(**dict(spec, root=str(Path(args.data_root) / spec["root"]))))
        indices = spread(args.frames, len(source))
        frames = [source[i] for i in indices]
        truths = torch.as_tensor(np.stack([f.T_cam_lidar for f in frames]))
        generator = torch.Generator().manual_seed(args.seed)
        perturbations = sample_perturbation(args.starts, 0.10, 5.0, generator=generator).numpy()
        results = []
        for k, dT in enumerate(perturbations):
            starts = [T @ np.linalg.inv(dT) for T in truths.numpy()]
            t0, c0 = time.perf_counter(), time.process_time()
            fit = refine_extrinsic(frames, starts, estimate=args.estimate)
            seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
            before = calibration_error(torch.as_tensor(np.stack(starts)), truths)
            after = calibration_error(torch.as_tensor(np.stack(fit.transforms(starts))), truths)
            row = {"dataset": name, "start": k, "seed": args.seed, "frames": len(frames),
                   "start_E_t": float(before["E_t"].mean()), "start_E_r": float(before["E_r"].mean()),
                   **{c: float(after[c].mean()) for c in COLUMNS},
                   "branch": fit.branch, "seconds": seconds, "cpu_seconds": cpu_seconds,
                   **{f"correction_{a}": float(v) for a, v in zip(("tx_m", "ty_m", "tz_m", "roll_deg",
                                                                   "pitch_deg", "yaw_deg"), fit.parameters)}}  # fmt: skip
            rows.append(row)
            results.append(row)
            print(f"  {name} start {k}: E_r {row['start_E_r']:.2f} -> {row['E_r']:.2f} deg "
                  f"(roll {row['E_roll']:.2f}, pitch {row['E_pitch']:.2f}, yaw {row['E_yaw']:.2f}), "
                  f"E_t {row['start_E_t']:.1f} -> {row['E_t']:.1f} cm, {fit.branch}, {seconds:.0f} s ({cpu_seconds:.0f} s CPU)",
                  flush=True)  # fmt: skip
            write_csv(args.csv, rows)
        summaries.append((title, len(frames), summarise(results)))
    for title, count, lines in summaries:
        print(f"\n### {title}: {args.starts} starts, {count} frames per calibration\n")
        print("\n".join(lines))


def summarise(results: list[dict]) -> list[str]:
    """Markdown table lines: median, 90th percentile and worst of E_r and E_t, the fraction within the goal."""
    import numpy as np

    E_r = np.array([r["E_r"] for r in results])
    E_t = np.array([r["E_t"] for r in results])
    start_r = np.array([r["start_E_r"] for r in results])
    start_t = np.array([r["start_E_t"] for r in results])
    seconds = np.array([r["seconds"] for r in results])
    cpu = np.array([r["cpu_seconds"] for r in results])
    lines = ["| | median | 90th percentile | worst |", "|---|---:|---:|---:|"]
    for label, v in (("start E_r (deg)", start_r), ("E_r (deg)", E_r), ("start E_t (cm)", start_t), ("E_t (cm)", E_t)):
        lines.append(f"| {label} | {np.median(v):.2f} | {np.percentile(v, 90):.2f} | {v.max():.2f} |")
    lines.append(f"\nwithin {GOAL_DEG} deg: {np.mean(E_r <= GOAL_DEG):.0%} of starts; "
                 f"E_t below its start: {np.mean(E_t < start_t):.0%}; {np.mean(seconds):.0f} s per calibration "
                 f"({seconds.min():.0f}-{seconds.max():.0f}; CPU {np.mean(cpu):.0f} s: on a busy machine the wall "
                 "time says little)")  # fmt: skip
    return lines


def write_csv(path: Path, rows: list[dict]) -> None:
    """All runs so far (rewritten after each, so an interrupted benchmark keeps its rows)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
