"""Control: does a trained model match the LiDAR to *this* camera image, or only apply a prior?

Runs a checkpoint on a test set three times: with each frame's own image, with the image of another
frame of the set (sample i gets the image of sample i + n/2: a frame half the set away, never the same
frame, though the real sets list every frame three times in a row), and with a uniform grey image. The depth image, K
and the perturbations stay the same. A model that matches the scan to the image corrects the
extrinsic only with the right image. If it does about as well with the wrong image, its corrections
come from what every frame shares, not from this frame: for a model trained on a nearly fixed rig, that
rig's extrinsic, which is nearly the same in every frame, read against the LiDAR's own scan pattern in the
depth image. ``--rig-rotation-deg 3`` tests synthetic frames whose true extrinsic varies by 3 degrees
per axis: such a prior fails there, and real matching would not.

    python experiments/image_swap_control.py --ckpt runs/synthetic_cpu/.../best.ckpt [--kitti]
        [--conditions own other grey]

``--conditions own`` alone is the model's accuracy one frame at a time.

Prints one markdown table per test set: mean errors (cm, degrees) and the mean absolute flow error
per image axis at the LiDAR points that own a pixel (u horizontal, v vertical; px).
"""

from __future__ import annotations

import argparse
import platform
from datetime import date
from pathlib import Path

import torch

from dxq_lightning.calibration.image_check import another_frame_shift, swapped_samples
from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import collate_calibration, render_batch_targets
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import calibration_error, gather_pixels
from dxq_lightning.model import DXQCalibrator

COLUMNS = ("E_t", "E_r", "E_roll", "E_pitch", "E_yaw")


def test_sets(
    data: Path,
    image_size: tuple[int, int],
    frames: int,
    kitti: bool,
    rig_rotation_deg: float | None = None,
    seed: int = 300,
) -> dict[str, list[SourceConfig]]:
    rig = "" if rig_rotation_deg is None else f", true rig rotation spread {rig_rotation_deg} deg"
    sets = {
        f"synthetic (seed {seed}{rig})": [
            SourceConfig(
                kind="synthetic",
                num_frames=frames,
                seed=seed,
                render_size=list(image_size),
                scan="fov",
                rig_rotation_deg=rig_rotation_deg,
            )
        ]
    }
    if kitti:
        sets["KITTI raw 10-19 + object, 3 perturbations each"] = [
            SourceConfig(
                kind="kitti_raw",
                root=str(data / "kitti_raw"),
                date="2011_09_26",
                sequences=["unknown"],
                start=10,
                repeat=3,
            ),
            SourceConfig(kind="kitti_object", root=str(data / "kitti_object"), split="training", repeat=3),
        ]
        # frames 8-14: held out from a fine-tune on frames 0-7 (checkpoints/README.md)
        sets["KITTI-360 frames 8-14, 3 perturbations each"] = [
            SourceConfig(
                kind="kitti360",
                root=str(data / "kitti360"),
                sequences=["2013_05_28_drive_unknown_sync"],
                start=8,
                repeat=3,
            )
        ]
    return sets


@torch.no_grad()
def run_condition(
    calibrator: DXQCalibrator, samples: list[dict], shift: int | None, batch_size: int
) -> dict[str, float]:
    """Mean errors over ``samples`` when sample ``i`` is shown the image of sample ``i + shift``
    (modulo the set size), or a uniform grey image where ``shift`` is None."""
    if shift is None:
        shown = [dict(s, image=torch.full_like(s["image"], 0.5)) for s in samples]
    else:
        shown = swapped_samples(samples, shift)
    errors = {k: [] for k in COLUMNS}
    flow_err = []
    for start in range(0, len(samples), batch_size):
        batch = collate_calibration(shown[start : start + batch_size])
        result = calibrator.calibrate_batch(batch)
        e = calibration_error(result.T_pred.double(), batch["T_gt"].double())
        for k in COLUMNS:
            errors[k].append(e[k])
        t = render_batch_targets(batch)["targets"]  # the ground-truth flow, for the flow error
        diff = result.flow - gather_pixels(t.flow, t.pixel)
        flow_err.append(diff[t.visible].abs())
    out = {k: torch.cat(v).mean().item() for k, v in errors.items()}
    u, v = torch.cat(flow_err).mean(0).tolist()
    return {**out, "flow_u": u, "flow_v": v}


def initial_errors(samples: list[dict]) -> dict[str, float]:
    batch = collate_calibration(samples)
    e = calibration_error(batch["T_init"].double(), batch["T_gt"].double())
    return {k: e[k].mean().item() for k in COLUMNS}


CONDITIONS = ("own", "other", "grey")
"""The images shown: the frame's own, another frame's (:func:`another_frame_shift`), a uniform grey one."""


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ckpt", type=Path, required=True, help="a DXQ-Net checkpoint")
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--frames", type=int, default=32, help="synthetic test frames")
    parser.add_argument("--seed", type=int, default=300, help="synthetic scene seed (300: the held-out test set of configs/synthetic_cpu.yaml)")
    parser.add_argument("--kitti", action="store_true", help="also the real KITTI frames in --data")
    parser.add_argument(
        "--rig-rotation-deg",
        type=float,
        help="synthetic scenes whose true extrinsic varies this much about the nominal rig (degrees per axis; "
        "default 0.6, the training data's)",
    )
    parser.add_argument("--image-size", type=int, nargs=2, default=(128, 416), metavar=("H", "W"))
    parser.add_argument(
        "--pixel-budget", type=int,
        help="see every image whole at its own aspect at this many pixels (a model trained with "
        "data.pixel_budget) instead of cropping it to --image-size",
    )
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS),
        help="the images shown (default: all three; own alone is the model's single-frame accuracy)",
    )
    parser.add_argument(
        "--max-points", type=int, default=0,
        help="LiDAR points per frame (0, the default: all in view, as the training recipe and dxq calibrate)",
    )
    args = parser.parse_args()
    if not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    torch.set_num_threads(args.threads)
    calibrator = DXQCalibrator.from_checkpoint(args.ckpt)
    size = tuple(args.image_size)

    print(f"checkpoint: {args.ckpt}")
    print(
        f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}"
    )
    for name, sources in test_sets(args.data, size, args.frames, args.kitti, args.rig_rotation_deg, args.seed).items():
        dm = DXQDataModule(
            test=sources, image_size=size, pixel_budget=args.pixel_budget, batch_size=args.batch_size,
            max_points=args.max_points or None, test_seed=7,
        )
        dm.setup("test")
        dataset = dm.dataset("test")
        samples = [dataset[i] for i in range(len(dataset))]
        n = len(samples)
        shifts = {"own": ("own image", 0), "other": ("image of another frame", another_frame_shift(n)),
                  "grey": ("uniform grey image", None)}  # fmt: skip
        conditions = dict(shifts[c] for c in args.conditions)
        shown = sorted({tuple(s["image"].shape[-2:]) for s in samples})
        if len(shown) > 1:
            raise SystemExit(f"{name}: frames of several sizes {shown}; the swap needs one size per set")
        print(f"\n#### {name} ({n} samples, {shown[0][0]}x{shown[0][1]})\n")
        print("| image shown | " + " | ".join(COLUMNS) + " | flow err u [px] | flow err v [px] |")
        print("|---|" + "---:|" * (len(COLUMNS) + 2))
        r = initial_errors(samples)
        print("| initial (no correction) | " + " | ".join(f"{r[k]:.2f}" for k in COLUMNS) + " | | |")
        for label, shift in conditions.items():
            r = run_condition(calibrator, samples, shift, args.batch_size)
            cells = " | ".join(f"{r[k]:.2f}" for k in (*COLUMNS, "flow_u", "flow_v"))
            print(f"| {label} | {cells} |")


if __name__ == "__main__":
    main()
