"""``dxq make-synthetic``: write a procedural dataset in the KITTI object layout."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.synthetic.camera import CAMERA_IMAGES
from dxq_lightning.data.synthetic.generator import SyntheticScenes
from dxq_lightning.data.synthetic.rig import RIG_ROTATION_DEG
from dxq_lightning.data.synthetic.writer import write_kitti_object
from dxq_lightning.safe_files import sigterm_as_interrupt

MAX_FRAMES = 1_000_000
MAX_IMAGE_SIDE = 8192
MAX_WORKERS = 256


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dxq make-synthetic",
        description=(
            "Generate procedural LiDAR-camera street scenes (synthetic, exact ground truth) and "
            "write them in the KITTI object layout: OUT/<split>/{velodyne,image_2,calib}."
        ),
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset root to create")
    parser.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="set seed; frame i depends only on (seed, i)")
    parser.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        default=(375, 1242),
        metavar=("H", "W"),
        help="image height and width (default 375 1242, KITTI's)",
    )
    scan = parser.add_mutually_exclusive_group()
    scan.add_argument(
        "--full-scan", dest="scan", action="store_const", const="full", help="360-degree scans (default)"
    )
    scan.add_argument(
        "--fov-scan",
        dest="scan",
        action="store_const",
        const="fov",
        help="only the rays that can reach the image (like velodyne_reduced; faster)",
    )
    parser.set_defaults(scan="full")
    parser.add_argument("--no-shadows", action="store_true", help="skip sun shadows (faster)")
    parser.add_argument(
        "--rig-rotation-deg", type=float, default=RIG_ROTATION_DEG,
        help=f"spread of the true camera rotation about the nominal rig, degrees per axis (default "
        f"{RIG_ROTATION_DEG}, KITTI-like; a few degrees stop a model from learning one extrinsic)",
    )  # fmt: skip
    parser.add_argument(
        "--camera-image", choices=CAMERA_IMAGES, default="photo",
        help="photo (default) or depth: the camera's own depth as a grey image, a diagnostic "
        "without the cross-modal gap",
    )  # fmt: skip
    parser.add_argument("--split", default="training", help="split folder name (default training)")
    parser.add_argument("--workers", type=int, default=1, help="generator processes (default 1)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out (its old frames of --split are removed)",
    )
    return parser


def make_synthetic_main(argv: list[str]) -> int:
    """Run ``dxq make-synthetic`` with the arguments after the sub-command; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    if not 1 <= args.frames <= MAX_FRAMES:
        parser.error(f"--frames must be from 1 to {MAX_FRAMES:,}, got {args.frames}")
    if not (8 <= min(args.image_size) and max(args.image_size) <= MAX_IMAGE_SIDE):
        parser.error(
            f"--image-size must be from 8 to {MAX_IMAGE_SIDE} pixels a side, got {args.image_size[0]} {args.image_size[1]}"
        )
    if not 1 <= args.workers <= MAX_WORKERS:
        parser.error(f"--workers must be from 1 to {MAX_WORKERS}, got {args.workers}")
    if not 0.0 <= args.rig_rotation_deg <= 10.0:
        parser.error(f"--rig-rotation-deg must be within [0, 10], got {args.rig_rotation_deg}")
    scenes = SyntheticScenes(
        args.frames,
        seed=args.seed,
        image_size=tuple(args.image_size),
        scan=args.scan,
        shadows=not args.no_shadows,
        rig_rotation_deg=args.rig_rotation_deg,
        camera_image=args.camera_image,
    )
    try:
        with sigterm_as_interrupt(), tqdm(total=args.frames, desc="make-synthetic", unit="frame") as bar:
            split_dir = write_kitti_object(
                scenes, args.out, args.split, args.overwrite, lambda _: bar.update(1), args.workers
            )
    except (DataError, ValueError) as err:
        sys.stderr.write(f"dxq make-synthetic: error: {err}\n")
        return 2
    except OSError as err:  # e.g. the disk filled up
        where = err.filename or args.out
        sys.stderr.write(
            f"dxq make-synthetic: error: {where}: {err.strerror or err}; --out {args.out} left as it was\n"
        )
        return 2
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM: the staging folder is already removed
        sys.stderr.write(f"\ndxq make-synthetic: interrupted; --out {args.out} left as it was\n")
        return getattr(err, "exit_code", 130)
    sys.stderr.write(f"wrote {args.frames} synthetic frames to {split_dir}\n")
    return 0
