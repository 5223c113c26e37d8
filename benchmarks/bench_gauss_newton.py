"""Time and accuracy: batched Gauss-Newton pose layer vs OpenCV PnP looped over the batch.

B frames x N correspondences on a synthetic KITTI-like rig (points at 5-50 m inside a
375x1242 image, +-10 cm / +-5 deg perturbations), three cases on the same data:

- ``exact``: exact correspondences;
- ``noise``: Gaussian pixel noise (``--noise`` px per component);
- ``outliers``: the noisy data with ``--outliers`` of the targets moved 20-150 px. The GN
  weights flag the outliers as 0 (``GN weighted``) or come from a synthetic sigma gated at
  0.5 (``GN gated``: outliers get a 10x larger sigma); ``cv2.solvePnP`` gets the inliers
  only (the same information as the weights); RANSAC-EPnP gets everything.

Methods, timed interleaved in the same run (median over ``--repeats``):
``GN default`` (``GaussNewtonPose()`` as constructed by default: at most 10 steps, stopping
once the correction still to come is below 1e-4 m / rad, float32 Jacobian, since no gradient
is needed), ``GN f64`` (float64 everywhere, a fixed count), ``GN f32-J`` (float32 Jacobian,
float64 residuals and solve), ``cv2.solvePnP`` (SOLVEPNP_ITERATIVE, extrinsic guess from
T_init) and ``cv2.solvePnPRansac`` (EPnP, via ``solve_pnp_ransac``), plus the GN forward +
backward time (training). Both libraries run on ``--threads`` threads.

    python benchmarks/bench_gauss_newton.py [--batch 32] [--points 5000] [--repeats 7] [--threads 1]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import cv2
import numpy as np
import torch

from dxq_lightning.geometry import (
    calibration_error,
    euler_to_matrix,
    inverse_transform,
    make_transform,
    project_points,
    sample_perturbation,
)
from dxq_lightning.model.gauss_newton import GaussNewtonPose, weights_from_uncertainty
from dxq_lightning.model.pnp_ransac import solve_pnp_ransac

F64 = torch.float64


def make_scene(batch, n, noise_px, outlier_fraction, seed):
    g = torch.Generator().manual_seed(seed)
    R_kitti = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], dtype=F64)
    R_gt = R_kitti @ euler_to_matrix(
        (torch.rand(batch, 3, generator=g, dtype=F64) * 2 - 1) * math.radians(2.0)
    )
    t_gt = (
        torch.tensor([0.06, -0.08, -0.27], dtype=F64)
        + (torch.rand(batch, 3, generator=g, dtype=F64) - 0.5) * 0.1
    )
    T_gt = make_transform(R_gt, t_gt)
    K = torch.tensor([[721.0, 0.0, 609.0], [0.0, 721.0, 172.0], [0.0, 0.0, 1.0]], dtype=F64).expand(
        batch, 3, 3
    )
    u = torch.rand(batch, n, generator=g, dtype=F64) * 1241
    v = torch.rand(batch, n, generator=g, dtype=F64) * 374
    z = 5.0 + torch.rand(batch, n, generator=g, dtype=F64) * 45.0
    cam = torch.stack([(u - 609.0) / 721.0 * z, (v - 172.0) / 721.0 * z, z], dim=-1)
    points = (cam - t_gt[:, None]) @ R_gt
    targets, _, _ = project_points(points, T_gt, K.contiguous())
    targets = targets + torch.randn(targets.shape, generator=g, dtype=F64) * noise_px
    outlier = torch.rand(batch, n, generator=g) < outlier_fraction
    sign = torch.where(torch.rand(batch, n, 2, generator=g) < 0.5, -1.0, 1.0).to(F64)
    shift = sign * (20.0 + torch.rand(batch, n, 2, generator=g, dtype=F64) * 130.0)
    targets = torch.where(outlier.unsqueeze(-1), targets + shift, targets)
    sigma = torch.where(outlier, 10.0, 1.0) * (1.0 + 0.2 * torch.rand(batch, n, generator=g, dtype=F64))
    T_init = T_gt @ inverse_transform(sample_perturbation(batch, generator=g))
    return {
        "points": points,
        "targets": targets,
        "K": K.contiguous(),
        "T_gt": T_gt,
        "T_init": T_init,
        "outlier": outlier,
        "sigma": sigma,
    }


def solve_pnp_iterative(points, targets, keep, K, T_init):
    """cv2.solvePnP (LM) per frame from the T_init guess, on the kept correspondences."""
    out = T_init.clone().numpy()
    P, uv, Kn, keep = points.numpy(), targets.numpy(), K.numpy(), keep.numpy()
    for b in range(P.shape[0]):
        rvec, _ = cv2.Rodrigues(out[b, :3, :3])
        tvec = out[b, :3, 3:].copy()
        _, rvec, tvec = cv2.solvePnP(
            P[b][keep[b]],
            uv[b][keep[b]],
            Kn[b],
            None,
            rvec,
            tvec,
            useExtrinsicGuess=True,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        out[b, :3, :3] = cv2.Rodrigues(rvec)[0]
        out[b, :3, 3] = tvec.ravel()
    return torch.from_numpy(out)


def run_case(name, scene, args):
    B, N = scene["points"].shape[:2]
    all_points = torch.ones(B, N, dtype=torch.bool)
    inliers = ~scene["outlier"]
    w_flag = inliers.to(F64)
    p, t, K, T_init = scene["points"], scene["targets"], scene["K"], scene["T_init"]
    methods = {}
    for it in args.iterations:
        gn64 = GaussNewtonPose(iterations=it, jacobian_dtype=F64)
        gn32 = GaussNewtonPose(iterations=it, jacobian_dtype=torch.float32)
        methods[f"GN f64 ({it} it)"] = lambda gn=gn64: gn(p, t, w_flag, all_points, K, T_init)[0]
        methods[f"GN f32-J ({it} it)"] = lambda gn=gn32: gn(p, t, w_flag, all_points, K, T_init)[0]
    # The layer as constructed by default: 10 steps at most, stopping on convergence (no grad).
    gn_default = GaussNewtonPose()
    methods["GN default"] = lambda: gn_default(p, t, w_flag, all_points, K, T_init)[0]
    it = args.iterations[0]
    gn64 = GaussNewtonPose(iterations=it, jacobian_dtype=F64)
    if scene["outlier"].any():
        methods[f"GN f64 gated ({it} it)"] = lambda: gn64(
            p, t, weights_from_uncertainty(scene["sigma"], all_points, mode="gated"), all_points, K, T_init
        )[0]
    methods["cv2.solvePnP (LM)"] = lambda: solve_pnp_iterative(p, t, inliers, K, T_init)
    methods["cv2.solvePnPRansac (EPnP)"] = lambda: solve_pnp_ransac(
        p, t, all_points, K, T_init, reprojection_error=args.ransac_threshold
    )[0]

    def train_step():
        tgt = t.clone().requires_grad_()
        T_pred, _ = gn64(p, tgt, w_flag, all_points, K, T_init)
        T_pred.sum().backward()
        return T_pred.detach()

    methods[f"GN f64 fwd+bwd ({it} it)"] = train_step

    times = {m: [] for m in methods}
    results = {}
    for _ in range(args.repeats):
        for m, fn in methods.items():
            with torch.no_grad() if "fwd+bwd" not in m else torch.enable_grad():
                start = time.perf_counter()
                results[m] = fn()
                times[m].append(time.perf_counter() - start)

    print(f"\n## case: {name}  (B={B}, N={N}, outliers {scene['outlier'].float().mean().item():.0%})")
    print(
        f"{'method':36s} {'median ms':>10s} {'rot mean':>10s} {'rot max':>10s} {'trans mean':>11s} {'trans max':>10s}"
    )
    print(f"{'':36s} {'':>10s} {'(deg)':>10s} {'(deg)':>10s} {'(cm)':>11s} {'(cm)':>10s}")
    for m in methods:
        err = calibration_error(results[m].to(F64), scene["T_gt"])
        print(
            f"{m:36s} {statistics.median(times[m]) * 1e3:10.1f} {err['E_r'].mean().item():10.2e} "
            f"{err['E_r'].max().item():10.2e} {err['E_t'].mean().item():11.2e} {err['E_t'].max().item():10.2e}"
        )
    ref = statistics.median(times["cv2.solvePnP (LM)"])
    for m in methods:
        if m.startswith("GN"):
            print(f"time ratio {m} / cv2.solvePnP: {statistics.median(times[m]) / ref:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--iterations", type=int, nargs="+", default=[3, 4], help="GN iteration counts")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--noise", type=float, default=0.5, help="pixel noise (px) for noise/outliers")
    parser.add_argument("--outliers", type=float, default=0.3)
    parser.add_argument("--ransac-threshold", type=float, default=3.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print(
        f"torch {torch.__version__}, opencv {cv2.__version__}, numpy {np.__version__}, "
        f"{platform.machine()}, threads={args.threads}, repeats={args.repeats}, "
        f"load average at start {os.getloadavg()[0]:.2f}"
    )
    cases = {
        "exact": (0.0, 0.0),
        f"noise {args.noise} px": (args.noise, 0.0),
        f"noise {args.noise} px + {args.outliers:.0%} outliers": (args.noise, args.outliers),
    }
    for name, (noise, outliers) in cases.items():
        run_case(name, make_scene(args.batch, args.points, noise, outliers, args.seed), args)
    print(f"\nload average at end {os.getloadavg()[0]:.2f} (2-core machine: > 2 means contention)")


if __name__ == "__main__":
    main()
