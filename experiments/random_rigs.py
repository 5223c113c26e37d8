"""Held-out randomized rigs, by family: does a checkpoint calibrate cameras and LiDARs it never saw?

Draws ``--frames`` synthetic scenes with randomized rigs (``rig: random``: 40-120 deg cameras of
aspect 4:3 to 4:1, LiDARs of 16 to 128 beams, mounts facing every way; seed 9100 by default, used
by no training or validation set), perturbs each by a fixed uniform ±10 cm / ±5 deg, and runs every
``--ckpt`` on the same samples. Each checkpoint sees the images as it was trained: whole at their
aspect (a model trained with ``data.pixel_budget``) or scaled and centre-cropped to its training
size (``--crop`` forces that for every checkpoint).

Prints, per checkpoint, markdown tables of the mean and median E_t (cm) and E_r (deg), at the start
and after calibration, and the share of frames made worse than their start, for all frames and per
rig family: by LiDAR model, by camera facing, by aspect (rounded), by horizontal field of view, and by how near
the scene is (the median depth of the points in view under the truth).

    python experiments/random_rigs.py --ckpt checkpoints/dxq_small_synthetic.ckpt [--ckpt other.ckpt]

``--rig-factors camera`` (or ``lidar``, ``mount``, any subset) draws only those parts of the same rigs and keeps
the KITTI-like rig's others, as ``experiments/rig_factors.py`` does for every subset.
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from collections import defaultdict
from datetime import date
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import SequentialSampler

from dxq_lightning.calibration.estimate import load_model, training_image_size, training_pixel_budget
from dxq_lightning.data.buckets import SizeBucketBatchSampler
from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.data.synthetic.random_rig import RIG_FACTORS
from dxq_lightning.geometry import calibration_error, project_points

DEPTH_BINS_M = (6.0, 10.0)
"""Edges of the view-depth groups (metres): near (a facade or hedge across a sidewalk), middle, far."""


def family_keys(scenes: SyntheticScenes, index: int) -> dict[str, str]:
    """The groups frame ``index`` is reported in."""
    rig = scenes.rig_of(index)
    H, W = rig.image_size
    hfov = math.degrees(2 * math.atan(W / 2 / rig.K[0, 0]))
    fov_bin = "40-70" if hfov < 70 else "70-95" if hfov < 95 else "95-120"
    return {"lidar": rig.lidar.name, "facing": rig.facing, "aspect": f"{W / H:.1f}", "hfov_deg": fov_bin}


def view_depths(batch: dict) -> torch.Tensor:
    """The median camera depth (m) of each sample's points that land in its image under ``T_gt``.

    Args:
        batch: a :func:`~dxq_lightning.data.dataset.collate_calibration` batch (``points`` (B, N, 3),
            ``point_mask`` (B, N), ``K`` (B, 3, 3), ``T_gt`` (B, 4, 4), ``image`` (B, 3, H, W)).

    Returns:
        ``(B,)`` float64; NaN for a sample with no point in view.
    """
    H, W = batch["image"].shape[-2:]
    uv, inv_depth, valid = project_points(batch["points"].double(), batch["T_gt"].double(), batch["K"].double())
    inside = valid & batch["point_mask"] & (uv[..., 0] >= -0.5) & (uv[..., 0] < W - 0.5)
    inside &= (uv[..., 1] >= -0.5) & (uv[..., 1] < H - 0.5)
    depth = torch.where(inside, 1.0 / inv_depth.clamp(min=1e-12), torch.full_like(inv_depth, float("nan")))
    return depth.nanmedian(dim=1).values


def depth_group(depth_m: float) -> str:
    """The view-depth group of a median depth (:data:`DEPTH_BINS_M`)."""
    near, far = DEPTH_BINS_M
    if not math.isfinite(depth_m):
        return "none in view"
    return f"< {near:g} m" if depth_m < near else f"{near:g}-{far:g} m" if depth_m < far else f">= {far:g} m"


DEPTH_ORDER = [depth_group(d) for d in (0.0, DEPTH_BINS_M[0], DEPTH_BINS_M[1], float("nan"))]


def held_out_scenes(frames: int, seed: int, pixel_budget: int = 256 * 832, scene_types=("street",),
                    rig: str = "random", rig_factors=RIG_FACTORS) -> SyntheticScenes:  # fmt: skip
    """The scenes of this script: randomized rigs (``rig="kitti"``: the KITTI-like one; ``rig_factors``: only
    some of camera, LiDAR and mount drawn), camera-view scans."""
    return SyntheticScenes(frames, seed=seed, scan="fov", rig=rig, pixel_budget=pixel_budget, rig_rotation_deg=3.0,
                           scene_types=list(scene_types), rig_factors=rig_factors)  # fmt: skip


def model_batches(checkpoint: dict, ckpt: Path, scenes: SyntheticScenes, batch_size: int, crop=None):
    """``scenes`` as the model at ``ckpt`` was trained to see them (whole at their aspect with its pixel budget,
    or scaled and centre-cropped to its training size; ``crop`` forces a size), perturbed uniformly within
    ±10 cm / ±5 deg (test seed 7). Returns ``(batches, view)``: ``(indices, collated batch)`` of one image size
    each, and a few words on the view."""
    budget = None if crop else training_pixel_budget(checkpoint, ckpt)
    size = tuple(crop) if crop else training_image_size(checkpoint, ckpt) or (256, 832)
    dataset = CalibrationDataset(
        scenes, image_size=size, pixel_budget=budget, split="test", seed=7, min_points=200
    )
    sampler = SizeBucketBatchSampler(SequentialSampler(dataset), batch_size, False, dataset.sizes())
    batches = ((indices, collate_calibration([dataset[i] for i in indices])) for indices in sampler)
    return batches, "whole image at its aspect" if budget else f"cropped to {size[0]}x{size[1]}"


def evaluate(ckpt: Path, scenes: SyntheticScenes, crop, batch_size: int, rounds: int | None,
             prior_strength: float | None = None, huber_delta: float | None = None):  # fmt: skip
    overrides = {} if rounds is None else {"refinement_rounds": rounds}
    calibrator, checkpoint = load_model(ckpt, **overrides)
    if prior_strength is not None:
        calibrator.pose_layer.prior_strength = float(prior_strength)
    if huber_delta is not None:  # 0: no kernel
        calibrator.pose_layer.huber_delta = float(huber_delta) or None
    batches, view = model_batches(checkpoint, ckpt, scenes, batch_size, crop)
    start_err, final_err, depth = {}, {}, {}
    for indices, batch in batches:
        result = calibrator.calibrate_batch(batch)
        e0 = calibration_error(batch["T_init"].double(), batch["T_gt"].double())
        e1 = calibration_error(result.T_pred.double().cpu(), batch["T_gt"].double())
        depths = view_depths(batch)
        for j, i in enumerate(indices):
            start_err[i] = (e0["E_t"][j].item(), e0["E_r"][j].item())
            final_err[i] = (e1["E_t"][j].item(), e1["E_r"][j].item())
            depth[i] = depths[j].item()
    return start_err, final_err, view, depth


def group_row(name: str, idx: list[int], start: dict, final: dict, translation_only: bool = False) -> str:
    """One markdown row from per-frame ``(E_t cm, E_r deg)`` at the start and after: the frames, the start's mean,
    the result's mean and median of each, and the share of frames made worse than their start (on either error,
    or on E_t alone with ``translation_only``)."""
    s = np.array([start[i] for i in idx])
    f = np.array([final[i] for i in idx])
    worse = f[:, 0] > s[:, 0] if translation_only else (f[:, 0] > s[:, 0]) | (f[:, 1] > s[:, 1])
    return (f"| {name} | {len(idx)} | {s[:, 0].mean():.2f} | {f[:, 0].mean():.2f} | {np.median(f[:, 0]):.2f} | "
            f"{s[:, 1].mean():.2f} | {f[:, 1].mean():.2f} | {np.median(f[:, 1]):.2f} | {100 * np.mean(worse):.0f} % |")  # fmt: skip


def table(title: str, groups: dict[str, list[int]], start: dict, final: dict, order=sorted) -> list[str]:
    """A markdown table of :func:`group_row` rows, the groups in ``order(groups)`` (default: by name)."""
    lines = [f"\n{title}\n", "| group | frames | E_t start | E_t mean | E_t median | E_r start | E_r mean | "
             "E_r median | worse than start |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    return lines + [group_row(name, groups[name], start, final) for name in order(groups)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, action="append", required=True, help="a checkpoint (repeat to compare)")
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--seed", type=int, default=9100, help="scene seed (9100: held out from every recipe stage)")
    parser.add_argument("--pixel-budget", type=int, default=256 * 832, help="pixels of every drawn image")
    parser.add_argument("--crop", type=int, nargs=2, metavar=("H", "W"), help="crop every image to this size")
    parser.add_argument("--rounds", type=int, help="refinement rounds (default: the checkpoint's)")
    parser.add_argument("--prior-strength", type=float, help="the pose layer's prior (default: the checkpoint's)")
    parser.add_argument("--huber-delta", type=float, help="the pose layer's Huber kernel in px (0: none; default: "
                        "the checkpoint's)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--scene-types", nargs="+", default=["street"], metavar="TYPE",
                        help="kinds of scene (default: the town street, as the tables in BENCHMARKS.md)")
    parser.add_argument("--rig-factors", nargs="+", choices=RIG_FACTORS, default=list(RIG_FACTORS), metavar="PART",
                        help="the parts of the rig drawn at random (camera, lidar, mount; default: all three), the "
                        "others the KITTI-like rig's")
    args = parser.parse_args(argv)
    for path in args.ckpt:
        if not path.is_file():
            parser.error(f"--ckpt {path}: no such file")
    torch.set_num_threads(args.threads)
    # the scenes order the factors themselves (SyntheticScenes checks them)
    scenes = held_out_scenes(args.frames, args.seed, args.pixel_budget, args.scene_types,
                             rig_factors=args.rig_factors)
    print(f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}")
    print(f"scenes: {args.frames} random rigs, seed {args.seed}, {args.pixel_budget} pixels, "
          f"{' / '.join(args.scene_types)}, drawn: {' + '.join(args.rig_factors)}; start uniform "
          "±10 cm / ±5 deg per axis (test seed 7)")
    keys = {i: family_keys(scenes, i) for i in range(args.frames)}
    for path in args.ckpt:
        t0 = time.perf_counter()
        start, final, view, depth = evaluate(path, scenes, args.crop, args.batch_size, args.rounds,
                                             args.prior_strength, args.huber_delta)
        print(f"\n### {path} ({view}; {time.perf_counter() - t0:.0f} s)")
        lines = table("all frames", {"all": sorted(final)}, start, final)
        for family in ("lidar", "facing", "aspect", "hfov_deg"):
            groups: dict[str, list[int]] = defaultdict(list)
            for i in final:
                groups[keys[i][family]].append(i)
            lines += table(f"by {family}", groups, start, final)
        groups = defaultdict(list)
        for i in final:
            groups[depth_group(depth[i])].append(i)
        lines += table("by view depth (median depth of the points in view)", groups, start, final,
                       order=lambda g: sorted(g, key=DEPTH_ORDER.index))
        print("\n".join(lines))


if __name__ == "__main__":
    main()
