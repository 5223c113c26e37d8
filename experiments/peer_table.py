"""Peer table: the initial extrinsic, the direct method, DXQ-Net, DXQ-Net + direct, CFNet-style base.

Same real frames, same perturbations for every row. Each data set is calibrated as one rig
(all its frames jointly): for every seed a perturbation ``dT`` is drawn uniformly per axis
(+-10 cm, +-5 degrees, the paper's range), every frame starts from ``T_gt @ inv(dT)``, and
the errors of the one result are averaged over the frames and then over the seeds.

    python experiments/peer_table.py --data-root DATA [--ckpt MODEL.ckpt] [--seeds 0 1 2]

Rows ``dxq``, ``dxq+mi`` and ``base`` need ``--ckpt`` (``base``: the same network with the
CFNet-style EPnP-RANSAC solver instead of the gated pose layer). Prints one markdown table
per data set (errors in cm / degrees, per LiDAR axis: x forward, y left, z up) and the wall
time per calibration; ``--threads`` (default 1) caps torch and NumPy threads.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

DATASETS = {
    "kitti_raw": ("KITTI raw 2011_09_26 (20 frames)",
                  dict(kind="kitti_raw", root="kitti_raw", date="2011_09_26", sequences=["unknown"])),
    "kitti360": ("KITTI-360 (15 frames)",
                 dict(kind="kitti360", root="kitti360", sequences=["2013_05_28_drive_unknown_sync"])),
    "kitti_object": ("KITTI object training, full scans (4 frames)",
                     dict(kind="kitti_object", root="kitti_object", split="training")),
    "kitti_odometry": ("KITTI odometry layout of raw frames 0-4 (5 frames)",
                       dict(kind="kitti_odometry", root="kitti_odometry_from_raw", sequences=["99"])),
}  # fmt: skip
COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", required=True, help="folder holding kitti_raw/, kitti360/, ...")
    p.add_argument("--ckpt", help="DXQ-Net checkpoint for the dxq, dxq+mi and base rows")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--datasets", nargs="+", choices=list(DATASETS), default=list(DATASETS))
    p.add_argument("--estimate", choices=("all", "rotation"), default="all", help="direct method's axes")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--skip-mi", action="store_true", help="leave out the direct method's own row (model rows only)")
    args = p.parse_args()
    if args.skip_mi and not args.ckpt:
        p.error("--skip-mi leaves only the model rows, which need --ckpt")
    return args


def main() -> None:
    args = parse_args()
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(args.threads)
    import numpy as np  # after the thread caps
    import torch

    from dxq_lightning.calibration.direct import refine_extrinsic
    from dxq_lightning.data.sources import SourceConfig, build_source
    from dxq_lightning.geometry import calibration_error, inverse_transform, sample_perturbation

    torch.set_num_threads(args.threads)
    model = load_rows_model(args.ckpt) if args.ckpt else None
    print(f"peer table: seeds {args.seeds}, perturbation +-10 cm / +-5 deg per axis, "
          f"{args.threads} thread(s), direct method --estimate {args.estimate}, "
          f"checkpoint {args.ckpt or 'none (dxq rows left out)'}\n")  # fmt: skip
    for name in args.datasets:
        title, spec = DATASETS[name]
        spec = dict(spec, root=str(Path(args.data_root) / spec["root"]))
        source = build_source(SourceConfig(**spec))
        frames = [source[i] for i in range(len(source))]
        truths = [f.T_cam_lidar for f in frames]
        table: dict[str, list[dict[str, float]]] = {}
        times: dict[str, list[float]] = {}

        def record(row: str, transforms, seconds: float) -> None:
            e = calibration_error(torch.as_tensor(np.stack(transforms)), torch.as_tensor(np.stack(truths)))
            table.setdefault(row, []).append({k: float(e[k].mean()) for k in COLUMNS})
            times.setdefault(row, []).append(seconds)

        for seed in args.seeds:
            dT = sample_perturbation(1, 0.10, 5.0, generator=torch.Generator().manual_seed(seed))[0].numpy()
            starts = [T @ np.linalg.inv(dT) for T in truths]
            record("initial", starts, 0.0)
            mi = None
            if not args.skip_mi:
                t0 = time.perf_counter()
                mi = refine_extrinsic(frames, starts, estimate=args.estimate)
                record("mi", mi.transforms(starts), time.perf_counter() - t0)
            if model is not None:
                for row, solver in (("dxq", "gauss_newton"), ("base", "epnp_ransac")):
                    t0 = time.perf_counter()
                    T = model(source, starts, solver)
                    record(row, [T] * len(frames), time.perf_counter() - t0)
                    if row == "dxq":  # its time includes the model's
                        both = refine_extrinsic(frames, [T] * len(frames), estimate=args.estimate)
                        record("dxq+mi", [both.T] * len(frames), time.perf_counter() - t0)
            a = table["initial"][-1]
            for row in ("mi", "dxq", "dxq+mi"):
                if row in table:
                    b = table[row][-1]
                    line = f"E_r {a['E_r']:.2f} deg -> {row} {b['E_r']:.2f} deg, E_t {a['E_t']:.1f} -> {b['E_t']:.1f} cm"
                    branch = f", {mi.branch} branch" if row == "mi" else ""
                    print(f"  {name} seed {seed}: start {line} ({times[row][-1]:.0f} s{branch})", flush=True)
        print(f"\n### {title}, {len(args.seeds)} perturbation(s)\n")
        print("| row | " + " | ".join(COLUMNS) + " | s / calibration |")
        print("|---|" + "---:|" * (len(COLUMNS) + 1))
        for row in ("initial", "mi", "dxq", "dxq+mi", "base"):
            if row in table:
                mean = {k: np.mean([r[k] for r in table[row]]) for k in COLUMNS}
                cells = " | ".join(f"{mean[k]:.2f}" for k in COLUMNS)
                print(f"| {row} | {cells} | {np.mean(times[row]):.1f} |")
        print(flush=True)


def load_rows_model(ckpt: str):
    """``calibrate(source, starts, solver) -> T``: one round of ``dxq calibrate``'s model path."""
    import dataclasses

    import numpy as np
    import torch

    from dxq_lightning.calibration import (
        estimate_frames,
        load_model,
        quality_weights,
        robust_se3_mean,
        training_image_size,
    )

    calibrator, checkpoint = load_model(ckpt, "cpu")
    size = training_image_size(checkpoint, ckpt)

    def calibrate(source, starts, solver: str) -> np.ndarray:
        calibrator.settings = dataclasses.replace(calibrator.settings, pose_solver=solver)
        H, W = size or tuple(s // 8 * 8 for s in source[0].image_size)
        start = lambda i, frame: starts[i]  # noqa: E731
        estimates = estimate_frames(calibrator, source, range(len(source)), start, (H, W), progress=False)
        done = [e for e in estimates if e.T_pred is not None]
        keys = ("mean_sigma_px", "rms_px", "kept_points", "ok")
        w = quality_weights(*(torch.tensor([getattr(e, k) for e in done]) for k in keys))
        if not bool((w > 0).any()):  # EPnP-RANSAC has no RMS: equal weights for the frames it solved
            w = torch.tensor([float(e.ok) for e in done], dtype=torch.float64)
        T = torch.as_tensor(np.stack([e.T_pred for e in done]))
        return robust_se3_mean(T, w).mean.numpy()

    return calibrate


if __name__ == "__main__":
    main()
