"""The direct method (``--method mi``) over the whole start range: a distribution, not a few seeds.

For every data set, ``--starts`` perturbations ``dT`` are drawn uniformly per axis (+-10 cm, +-5 degrees,
the paper's range) from ``--seed``; every frame starts from ``T_gt @ inv(dT)`` and all frames are
calibrated jointly as one rig, as ``dxq calibrate --method mi`` does. Every finished start appends one
row to ``--csv`` (its errors, every branch's errors, the arbiter's choice, wall and CPU time), and a run
again with the same file skips the starts it already holds: an interrupted benchmark continues where it
stopped. The summary (median, 90th percentile and worst of E_r and E_t, the start's too, the fraction
within 0.5 degree) is computed from the rows in the file.

    python experiments/direct_start_range.py --data-root DATA --csv OUT.csv [--datasets kitti_object kitti360
        kitti_raw] [--starts 30] [--seed 11] [--frames 0] [--threads 1] [--summary-only] [--replay OLD.csv]

``--replay OLD.csv`` takes the starts of ``OLD.csv`` (a file of this benchmark written before the wider search
of the arbiter's score existed, ``calibration/direct/wide_search.py``) and runs only that last step from each
recorded result. The search before it is unchanged and deterministic, so the row is what a full run gives now,
in a minute or two instead of five; such rows say ``replayed: 1``, and their time is the old run's plus the step's.

``--frames N`` uses N frames spread evenly over the data set (0: all). Errors are the paper's, in the
LiDAR frame (x forward, y left, z up on KITTI): ``E_t`` in cm, ``E_r`` in degrees. Seeds 0 to 4 were used
while the method was developed; report others (the starts of different seeds do not overlap).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

from peer_table import DATASETS

COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")
CORRECTION = ("tx_m", "ty_m", "tz_m", "roll_deg", "pitch_deg", "yaw_deg")
KEY = ("dataset", "seed", "start", "frames", "estimate")
GOAL_DEG = 0.5
NAMES = ("kitti_raw", "kitti360", "kitti_object")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", default=os.environ.get("DXQ_DATA_ROOT"),
                   help="folder holding kitti_raw/, kitti360/, kitti_object/ (default: $DXQ_DATA_ROOT)")
    p.add_argument("--datasets", nargs="+", choices=NAMES, default=["kitti_object", "kitti360", "kitti_raw"])
    p.add_argument("--starts", type=int, default=30, help="random starts per data set")
    p.add_argument("--seed", type=int, default=11, help="seed of the starts (0-4 were used in development)")
    p.add_argument("--frames", type=int, default=0, help="frames per calibration, spread over the set (0: all)")
    p.add_argument("--estimate", choices=("all", "rotation"), default="all", help="the direct method's axes")
    p.add_argument("--csv", type=Path, required=True, help="rows are appended; finished starts are skipped")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--summary-only", action="store_true", help="print the summary of --csv, run nothing")
    p.add_argument("--replay", type=Path, help="a file written before the wider search: run only that step from its rows")
    args = p.parse_args(argv)
    if not args.summary_only and (not args.data_root or not Path(args.data_root).is_dir()):
        p.error(f"--data-root {args.data_root!r}: not a folder (or set DXQ_DATA_ROOT)")
    if args.starts < 1 or args.frames < 0:
        p.error("--starts must be >= 1 and --frames >= 0")
    if args.csv.exists() and not args.csv.is_file():
        p.error(f"--csv {args.csv}: not a file")
    if args.replay is not None and not args.replay.is_file():
        p.error(f"--replay {args.replay}: not a file")
    return args


def spread(count: int, available: int) -> list[int]:
    """``count`` indices spread evenly over ``range(available)`` (all of them when ``count`` is 0)."""
    if count <= 0 or count >= available:
        return list(range(available))
    step = (available - 1) / (count - 1) if count > 1 else 0.0
    return sorted({round(k * step) for k in range(count)})


def read_rows(path: Path) -> list[dict]:
    """The rows of ``path`` (none when it does not exist), numbers as floats where they parse."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for k, v in row.items():
            try:
                row[k] = float(v)
            except (TypeError, ValueError):
                pass
    return rows


def row_key(row: dict) -> tuple:
    """What identifies a start: data set, seed, start index, frame count, estimate."""
    return tuple(str(int(row[k])) if isinstance(row[k], float) else str(row[k]) for k in KEY)


def append_row(path: Path, row: dict) -> None:
    """Append ``row`` to ``path`` (with the header when the file is new or empty); the columns must match."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
        if header != list(row):
            raise SystemExit(f"--csv {path}: its columns differ from this benchmark's; use a new file")
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)
        f.flush()
        os.fsync(f.fileno())


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if not args.summary_only:
        run(args)
    print_summary(read_rows(args.csv), args)


def run(args: argparse.Namespace) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(args.threads)
    import numpy as np  # after the thread caps
    import torch

    from dxq_lightning.calibration.direct import correction_matrix, refine_extrinsic
    from dxq_lightning.data.sources import SourceConfig, build_source
    from dxq_lightning.geometry import sample_perturbation

    torch.set_num_threads(args.threads)
    print(f"direct method over the start range: {args.starts} starts per data set, seed {args.seed}, "
          f"uniform +-10 cm / +-5 deg per axis, --estimate {args.estimate}, {args.threads} thread(s)\n")  # fmt: skip
    done = {row_key(r) for r in read_rows(args.csv)}
    replayed = None if args.replay is None else {row_key(r): r for r in read_rows(args.replay)}
    for name in args.datasets:
        _, spec = DATASETS[name]
        source = build_source(SourceConfig(**dict(spec, root=str(Path(args.data_root) / spec["root"]))))
        frames = [source[i] for i in spread(args.frames, len(source))]
        truths = torch.as_tensor(np.stack([f.T_cam_lidar for f in frames]))
        generator = torch.Generator().manual_seed(args.seed)
        perturbations = sample_perturbation(args.starts, 0.10, 5.0, generator=generator).numpy()
        for k, dT in enumerate(perturbations):
            key = {"dataset": name, "seed": args.seed, "start": k, "frames": len(frames), "estimate": args.estimate}
            if row_key(key) in done:
                continue
            starts = [T @ np.linalg.inv(dT) for T in truths.numpy()]
            if replayed is not None:
                old = replayed.get(row_key(key))
                if old is not None:
                    append_row(args.csv, replay_row(old, key, frames, starts, truths))
                continue
            t0, c0 = time.perf_counter(), time.process_time()
            fit = refine_extrinsic(frames, starts, estimate=args.estimate)
            seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0

            before, after = mean_errors(starts, truths), mean_errors(fit.transforms(starts), truths)
            row = {**key, "start_E_t": before["E_t"], "start_E_r": before["E_r"], **after,
                   "branch": fit.branch, "seconds": round(seconds, 1), "cpu_seconds": round(cpu_seconds, 1)}  # fmt: skip
            for b, q in fit.branches.items():
                D = correction_matrix(np.concatenate([q[:3], np.deg2rad(q[3:])]))
                e = mean_errors([T @ D for T in starts], truths)
                row |= {f"{b}_E_r": e["E_r"], f"{b}_E_t": e["E_t"]}
            if fit.arbitration is not None:
                for b, s, inside in zip(fit.branches, fit.arbitration.scores, fit.arbitration.in_range):
                    row |= {f"{b}_score": s, f"{b}_in_range": int(inside)}
            row |= {f"correction_{a}": float(v) for a, v in zip(CORRECTION, fit.parameters)}
            wide = fit.wide_search
            row |= {"wide_replaced": int(wide is not None and wide.replaced),
                    "wide_moved_deg": 0.0 if wide is None else wide.moved_deg, "replayed": 0}  # fmt: skip
            append_row(args.csv, row)
            print(f"  {name} start {k}: E_r {row['start_E_r']:.2f} -> {row['E_r']:.2f} deg "
                  f"(roll {row['E_roll']:.2f}, pitch {row['E_pitch']:.2f}, yaw {row['E_yaw']:.2f}), "
                  f"E_t {row['start_E_t']:.1f} -> {row['E_t']:.1f} cm, {fit.branch}, {seconds:.0f} s "
                  f"({cpu_seconds:.0f} s CPU)", flush=True)  # fmt: skip


def mean_errors(transforms: list, truths) -> dict:
    """The paper's errors of ``transforms`` (each ``(4, 4)``) against ``truths (N, 4, 4)``, averaged over the frames."""
    import numpy as np
    import torch

    from dxq_lightning.geometry import calibration_error

    e = calibration_error(torch.as_tensor(np.stack(transforms)), truths)
    return {c: float(e[c].mean()) for c in COLUMNS}


def replay_row(old: dict, key: dict, frames: list, starts: list, truths) -> dict:
    """``old``'s row with its result moved by the wider search of the arbiter's score (``--replay``)."""
    import numpy as np

    from dxq_lightning.calibration.direct import correction_matrix, prepare_view
    from dxq_lightning.calibration.direct.arbiter import START_RANGE
    from dxq_lightning.calibration.direct.refine import pyramid_levels, search_bounds
    from dxq_lightning.calibration.direct.wide_search import search_wider

    t0, c0 = time.perf_counter(), time.process_time()
    views = [prepare_view(f, T, pyramid_levels()) for f, T in zip(frames, starts)]  # as refine_extrinsic
    p = np.array([float(old[f"correction_{a}"]) for a in CORRECTION])
    p[3:] = np.deg2rad(p[3:])
    p, wide = search_wider(views, p, 32, "nid", search_bounds(), START_RANGE)
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    D = correction_matrix(p)
    row = dict(old) | key | mean_errors([T @ D for T in starts], truths)
    row |= {"seconds": round(float(old["seconds"]) + seconds, 1),
            "cpu_seconds": round(float(old["cpu_seconds"]) + cpu_seconds, 1)}  # fmt: skip
    row |= {f"correction_{a}": float(v) for a, v in zip(CORRECTION, wide.after)}
    row |= {"wide_replaced": int(wide.replaced), "wide_moved_deg": wide.moved_deg, "replayed": 1}
    print(f"  {key['dataset']} start {key['start']} (replayed): E_r {old['E_r']:.2f} -> {row['E_r']:.2f} deg, "
          f"moved {wide.moved_deg:.2f} deg, {seconds:.0f} s", flush=True)
    return row


def print_summary(rows: list[dict], args: argparse.Namespace) -> None:
    """One table per data set over the rows of this seed and estimate that are in the file."""
    for name in args.datasets:
        mine = [r for r in rows if r["dataset"] == name and int(r["seed"]) == args.seed
                and r["estimate"] == args.estimate]  # fmt: skip
        if not mine:
            continue
        frames = sorted({int(r["frames"]) for r in mine})
        counts = "/".join(map(str, frames))
        print(f"\n### {name}: {len(mine)} starts (seed {args.seed}), {counts} frames per calibration\n")
        print("\n".join(summarise(mine)))


def summarise(results: list[dict]) -> list[str]:
    """Markdown table lines: median, 90th percentile and worst of E_r and E_t (and the start's), the
    fraction within the goal, how often the arbiter chose the branch that ended nearer the truth."""
    import numpy as np

    def column(name: str) -> np.ndarray:
        return np.array([float(r[name]) for r in results])

    lines = ["| | median | 90th percentile | worst |", "|---|---:|---:|---:|"]
    for label, key in (("start E_r (deg)", "start_E_r"), ("E_r (deg)", "E_r"), ("start E_t (cm)", "start_E_t"),
                       ("E_t (cm)", "E_t")):  # fmt: skip
        v = column(key)
        lines.append(f"| {label} | {np.median(v):.2f} | {np.percentile(v, 90):.2f} | {v.max():.2f} |")
    E_r, seconds, cpu = column("E_r"), column("seconds"), column("cpu_seconds")
    lines.append(f"\nwithin {GOAL_DEG} deg: {np.mean(E_r <= GOAL_DEG):.0%} of starts, within 1 deg: "
                 f"{np.mean(E_r <= 1.0):.0%}; E_t 1 mm or more below its start: "
                 f"{np.mean(column('E_t') <= column('start_E_t') - 0.1):.0%}; "
                 f"{np.mean(seconds):.0f} s per calibration ({seconds.min():.0f}-{seconds.max():.0f}; CPU "
                 f"{np.mean(cpu):.0f} s: on a busy machine the wall time says little)")  # fmt: skip
    branches = sorted({k[: -len("_E_r")] for r in results for k in r if k.endswith("_E_r") and k != "start_E_r"})
    if branches:
        best = np.min([column(f"{b}_E_r") for b in branches], axis=0)
        chosen = np.array([float(r[f"{r['branch']}_E_r"]) for r in results])
        lines.append(f"the arbiter chose the branch nearer the truth (E_r) on {np.mean(chosen <= best + 1e-9):.0%} "
                     f"of starts; the nearer branch alone: median {np.median(best):.2f}, worst {best.max():.2f} deg")  # fmt: skip
    if all("wide_moved_deg" in r for r in results):
        moved = column("wide_moved_deg")
        lines.append(f"the wider search of the arbiter's score moved the rotation by more than 1 deg on "
                     f"{np.mean(moved > 1.0):.0%} of starts, by 0.1-1 deg on {np.mean((moved > 0.1) & (moved <= 1.0)):.0%} "
                     f"({int(column('replayed').sum())} of {len(results)} rows replayed)")  # fmt: skip
    return lines


if __name__ == "__main__":
    main()
