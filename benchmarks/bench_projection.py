"""Time: one real ~120k-point scan -> 375x1242 inverse-depth image + calibration flow.

Times the renderer, `render_calibration_targets` (what training, the datasets and inference use:
depth image, flow and mask plus `uv` of every point under `T_init`, the pixel of every point and
visibility), against a plain per-point Python loop in the same run. Its two outputs that training
never reads, `uv` under `T_gt` and the owner image, are built on demand; their cost is printed too.

    python benchmarks/bench_projection.py [--data ../shared/data] [--repeats 50] [--threads 2]
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from dxq_lightning.data.kitti import KittiObject
from dxq_lightning.geometry import inverse_transform, render_calibration_targets, sample_perturbation


def full_targets(points, K, T_gt, T_init, H, W):
    t = render_calibration_targets(points, K, T_gt, T_init, H, W)
    return t.depth, t.flow, t.mask


def median_ms(fn, args, repeats):
    fn(*args)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def python_loop(points, K, T_gt, T_init, H, W):
    """Reference: the same z-buffer and flow, one point at a time."""
    depth = np.zeros((H, W))
    flow = np.zeros((2, H, W))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for p in points:
        xi = T_init[:3, :3] @ p + T_init[:3, 3]
        if xi[2] <= 0.1:
            continue
        ui, vi = fx * xi[0] / xi[2] + cx, fy * xi[1] / xi[2] + cy
        c, r = math.floor(ui + 0.5), math.floor(vi + 0.5)
        if not (0 <= c < W and 0 <= r < H) or 1.0 / xi[2] <= depth[r, c]:
            continue
        xg = T_gt[:3, :3] @ p + T_gt[:3, 3]
        depth[r, c] = 1.0 / xi[2]
        flow[0, r, c] = fx * xg[0] / xg[2] + cx - ui
        flow[1, r, c] = fy * xg[1] / xg[2] + cy - vi
    return depth, flow


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--loop-repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    frame = KittiObject(args.data / "kitti_object", split="training")[2]  # 000002, a full scan
    H, W = frame.image_size
    points = torch.from_numpy(frame.points[:, :3]).float()[None]
    K = torch.from_numpy(frame.K).float()[None]
    T_gt = torch.from_numpy(frame.T_cam_lidar).float()[None]
    dT = sample_perturbation(1, generator=torch.Generator().manual_seed(0)).float()
    T_init = T_gt @ inverse_transform(dT)

    args32 = (points, K, T_gt, T_init, H, W)
    full_ms = median_ms(full_targets, args32, args.repeats)
    targets = render_calibration_targets(*args32)
    uv_gt_ms = median_ms(lambda: targets.uv_gt, (), args.repeats)
    winner_ms = median_ms(lambda: targets.winner, (), args.repeats)

    p64, K64 = points[0].double().numpy(), K[0].double().numpy()
    Tg64, Ti64 = T_gt[0].double().numpy(), T_init[0].double().numpy()
    loop_times = []
    for _ in range(args.loop_repeats):
        t0 = time.perf_counter()
        ref_depth, ref_flow = python_loop(p64, K64, Tg64, Ti64, H, W)
        loop_times.append(time.perf_counter() - t0)
    loop_ms = statistics.median(loop_times) * 1e3

    # The two must agree, or the timing means nothing (in float64: float32 rounding moves a
    # few points across pixel borders, which changes the owner of those pixels).
    depth64, flow64, _ = full_targets(points.double(), K.double(), T_gt.double(), T_init.double(), H, W)
    same_pixels = np.array_equal(ref_depth > 0, depth64[0, 0].numpy() > 0)
    max_depth_diff = float(np.abs(ref_depth - depth64[0, 0].numpy()).max())
    max_flow_diff = float(np.abs(ref_flow - flow64[0].numpy()).max())

    print(f"frame: kitti_object/training {frame.frame_id}, {points.shape[1]} points, {H}x{W}")
    print(f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(f"render_calibration_targets : median {full_ms:.2f} ms over {args.repeats} runs")
    print(f"  on demand: .uv_gt {uv_gt_ms:.2f} ms, .winner {winner_ms:.2f} ms")
    print(f"python loop reference      : median {loop_ms:.0f} ms over {args.loop_repeats} runs")
    print(f"speed-up vs the loop: {loop_ms / full_ms:.0f}x; occupied pixels {int(targets.mask.sum())}")
    print(
        f"agreement with the loop, float64: same occupied pixels = {same_pixels}, "
        f"max |inverse depth diff| = {max_depth_diff:.1e}, max |flow diff| = {max_flow_diff:.1e} px"
    )


if __name__ == "__main__":
    main()
