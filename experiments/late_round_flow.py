"""What limits the translation on randomized rigs: the flow of the last refinement round.

On held-out randomized rigs the shipped model corrects the rotation and barely the translation. This
script looks at the last round, where the rotation is nearly right and the residual flow is mostly the
translation's parallax. It runs a checkpoint on ``--frames`` random-rig scenes (seed 9300 by default:
the tuning rigs, used by no training set) as ``dxq`` does, then, from the start of its last round:

- the errors after every round (the calibrator's own result);
- the median absolute flow error of the points the pose layer weights, per image axis, against the
  median true residual flow at those points;
- the pose layer without its prior on the network's flow; on the true flow (exact: the wiring check);
  and on the true flow plus the network's error vectors shuffled among the points of each frame (same
  errors and weights, spatial structure destroyed).

If the shuffled errors give a far smaller pose error than the network's own, the errors are shared by
the points of a frame: they look like a motion, and averaging more points does not remove them.

    python experiments/late_round_flow.py --ckpt checkpoints/dxq_small_anyrig.ckpt [--frames 32] [--seed 9300] \
        [--rig kitti]

Prints a markdown table: E_t mean and median (cm), E_x / E_y / E_z (cm), E_r (deg).
"""

from __future__ import annotations

import argparse
import copy
import platform
from datetime import date
from pathlib import Path

import numpy as np
import torch

from random_rigs import held_out_scenes, model_batches  # the same scenes and starts

from dxq_lightning.calibration.estimate import load_model
from dxq_lightning.geometry import calibration_error, render_calibration_targets

ERROR_COLUMNS = ("E_t", "E_x", "E_y", "E_z", "E_r")


def _errors(T: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """(B, 5): :data:`ERROR_COLUMNS` of ``T`` against ``T_gt``."""
    e = calibration_error(T.double(), T_gt.double())
    return torch.stack([e[k] for k in ERROR_COLUMNS], 1)


def late_round_rows(calibrator, batch: dict, generator: torch.Generator) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The rows of one batch, ``{label: (B, 5) errors}``, and ``(B, 4)`` flow statistics of its last
    round: median |error| in u and v, median |true residual flow| in u and v (px, weighted points)."""
    T_gt = batch["T_gt"]
    rows: dict[str, torch.Tensor] = {"start": _errors(batch["T_init"], T_gt)}
    with torch.no_grad():
        result = calibrator.calibrate_batch(batch)
        for r, T in enumerate(result.rounds, start=1):
            rows[f"round {r}"] = _errors(T, T_gt)
        start = result.rounds[-2] if len(result.rounds) > 1 else batch["T_init"]
        start = start.float()
        H, W = batch["image"].shape[-2:]
        intensity = batch["intensity"] if calibrator.lidar_intensity else None
        targets = render_calibration_targets(
            batch["points"].float(), batch["K"].float(), T_gt.float(), start, H, W,
            point_mask=batch["point_mask"], intensity=intensity,
        )  # fmt: skip
        flow_map, sigma_map, _ = calibrator.predict(batch["image"], calibrator.lidar_input(targets))
        T_last, _, per_point = calibrator.solve_from_maps(batch["points"], batch["K"], start, targets, flow_map, sigma_map)
        rows["last round, recomputed"] = _errors(T_last, T_gt)
        weights, visible = per_point["weights"], per_point["visible"]
        weighted = visible & (weights.reshape(*weights.shape[:2], -1).sum(-1) > 0)
        error = per_point["corrected"] - targets.uv_gt
        residual = targets.uv_gt - targets.uv_init
        stats = torch.stack(
            [
                torch.cat([error[i][weighted[i]].abs().median(0).values, residual[i][weighted[i]].abs().median(0).values])
                for i in range(error.shape[0])
            ]
        )
        no_prior = copy.deepcopy(calibrator.pose_layer)
        no_prior.prior_strength = 0.0
        points, K = batch["points"], batch["K"]
        rows["last round, no prior"] = _errors(no_prior(points, per_point["corrected"], weights, visible, K, start)[0], T_gt)
        rows["true flow, no prior"] = _errors(no_prior(points, targets.uv_gt, visible.float(), visible, K, start)[0], T_gt)
        shuffled = error.clone()
        for i in range(error.shape[0]):
            idx = weighted[i].nonzero().squeeze(1)
            shuffled[i, idx] = error[i, idx[torch.randperm(len(idx), generator=generator)]]
        for label, layer in (("no prior", no_prior), ("the checkpoint's prior", calibrator.pose_layer)):
            T, _ = layer(points, targets.uv_gt + shuffled, weights, visible, K, start)
            rows[f"errors shuffled among points, {label}"] = _errors(T, T_gt)
    return rows, stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--seed", type=int, default=9300, help="scene seed (9300: the tuning rigs)")
    parser.add_argument("--rig", choices=("random", "kitti"), default="random",
                        help="randomized rigs, or the KITTI-like rig of the training scenes")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    if not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    torch.set_num_threads(args.threads)
    calibrator, checkpoint = load_model(args.ckpt)
    generator = torch.Generator().manual_seed(0)
    rows: dict[str, list[torch.Tensor]] = {}
    stats = []
    scenes = held_out_scenes(args.frames, args.seed, rig=args.rig)
    batches, _ = model_batches(checkpoint, args.ckpt, scenes, args.batch_size)
    for _, batch in batches:
        batch_rows, batch_stats = late_round_rows(calibrator, batch, generator)
        for label, errors in batch_rows.items():
            rows.setdefault(label, []).append(errors)
        stats.append(batch_stats)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}")
    rigs = "random rigs" if args.rig == "random" else "scenes of the KITTI-like rig"
    print(f"{args.ckpt}: {args.frames} {rigs}, seed {args.seed}; start uniform ±10 cm / ±5 deg (test seed 7)\n")
    s = torch.cat(stats).mean(0).tolist()
    print(f"last round, weighted points: median |flow error| u {s[0]:.2f} / v {s[1]:.2f} px; "
          f"median |true residual flow| u {s[2]:.2f} / v {s[3]:.2f} px (means over frames)\n")  # fmt: skip
    print("| row | E_t mean | E_t median | E_x | E_y | E_z | E_r |\n|---|---:|---:|---:|---:|---:|---:|")
    for label, parts in rows.items():
        a = torch.cat(parts).numpy()
        print(f"| {label} | {a[:, 0].mean():.2f} | {np.median(a[:, 0]):.2f} | {a[:, 1].mean():.2f} | "
              f"{a[:, 2].mean():.2f} | {a[:, 3].mean():.2f} | {a[:, 4].mean():.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
