"""``dxq make-synthetic``: write a procedural dataset in the KITTI object layout."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Literal

from dxq_lightning.cli.options import ToolParser

__all__ = ["build_parser", "make_synthetic_main"]

MAX_FRAMES = 1_000_000
MAX_IMAGE_SIDE = 8192
MAX_WORKERS = 256


def build_parser() -> ToolParser:
    from dxq_lightning.data.sizing import DEFAULT_PIXEL_BUDGET
    from dxq_lightning.data.synthetic.camera import CAMERA_IMAGES
    from dxq_lightning.data.synthetic.scene_types import SCENE_TYPES
    from dxq_lightning.data.synthetic.rig import RIG_ROTATION_DEG

    p = ToolParser(
        "dxq make-synthetic",
        "Generate procedural LiDAR-camera street scenes (synthetic, exact ground truth) and "
        "write them in the KITTI object layout: OUT/<split>/{velodyne,image_2,calib}.",
        "dxq make-synthetic --out data/synthetic --frames 200 --image_size 256 832",
    )
    p.option("out", type=str, help="dataset root to create (required)")
    p.option("frames", type=int, default=100, help="number of frames")
    p.option("seed", type=int, default=0, help="set seed; frame i depends only on (seed, i)")
    p.option("image_size", type=int, nargs=2, default=[375, 1242], metavar=("H", "W"),
             help="image height and width (KITTI's by default)")  # fmt: skip
    p.option("scan", type=Literal["full", "fov"], default="full",
             help="full: 360-degree scans; fov: only the rays that can reach the image (like velodyne_reduced; faster)")  # fmt: skip
    for flag, scan in (("--full-scan", "full"), ("--fov-scan", "fov")):
        p.add_argument(flag, dest="scan", action="store_const", const=scan, default="full", help=f"--scan {scan}")
        p.renamed.append((flag, f"--scan {scan}"))
    p.option("shadows", type=bool, default=True, help="sun shadows (false is faster)")
    p.add_argument("--no-shadows", dest="shadows", action="store_false", help="--shadows false")
    p.renamed.append(("--no-shadows", "--shadows false"))
    p.option(
        "rig_rotation_deg", type=float, default=RIG_ROTATION_DEG,
        help="spread of the true camera rotation about the nominal rig, degrees per axis (KITTI-like by "
        "default; a few degrees stop a model from learning one extrinsic)",
    )  # fmt: skip
    p.option(
        "camera_image", type=Literal[CAMERA_IMAGES], default="photo",
        help="photo or depth: the camera's own depth as a grey image, a diagnostic without the cross-modal gap",
    )  # fmt: skip
    p.option(
        "rig", type=Literal["kitti", "random"], default="kitti",
        help="kitti: a KITTI-like camera, HDL-64E and mount; random: every frame draws its own camera, LiDAR "
        "and mount (docs/synthetic.md) and its image has the camera's aspect at --pixel_budget pixels "
        "(--image_size is then not used)",
    )  # fmt: skip
    p.option("pixel_budget", type=int, default=DEFAULT_PIXEL_BUDGET,
             help="--rig random: pixels of every image (256 x 832's by default)")  # fmt: skip
    p.option("scene_types", type=str, nargs="+", default=["street"], metavar="TYPE",
             help=f"kinds of scene, drawn uniformly: {', '.join(SCENE_TYPES)} (a type listed twice is drawn twice as often)")  # fmt: skip
    p.option("split", type=str, default="training", help="split folder name")
    p.option("workers", type=int, default=1, help="generator processes")
    p.option("overwrite", action="store_true", help="write into a non-empty --out (its old frames of --split are removed)")
    return p


def _bad_option(args) -> str | None:
    """The message for the first count out of its bounds, or None."""
    if not args.out:
        return "--out is required"
    if not 1 <= args.frames <= MAX_FRAMES:
        return f"--frames must be from 1 to {MAX_FRAMES:,}, got {args.frames}"
    if not (8 <= min(args.image_size) and max(args.image_size) <= MAX_IMAGE_SIDE):
        h, w = args.image_size
        return f"--image_size must be from 8 to {MAX_IMAGE_SIDE} pixels a side, got {h} {w}"
    if not 1 <= args.workers <= MAX_WORKERS:
        return f"--workers must be from 1 to {MAX_WORKERS}, got {args.workers}"
    if not 0.0 <= args.rig_rotation_deg <= 10.0:
        return f"--rig_rotation_deg must be within [0, 10], got {args.rig_rotation_deg}"
    from dxq_lightning.data.sizing import check_pixel_budget
    from dxq_lightning.data.synthetic.scene_types import check_scene_types

    try:
        check_pixel_budget(args.pixel_budget, "--pixel_budget")
        check_scene_types(args.scene_types, "--scene_types")
    except ValueError as err:
        return str(err)
    return None


def make_synthetic_main(argv: Sequence[str]) -> int:
    """Run ``dxq make-synthetic`` with the arguments after the sub-command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_or_exit_code(argv)
    if isinstance(args, int):
        return args
    problem = _bad_option(args)
    if problem:
        return parser.usage_error(problem)

    from tqdm import tqdm

    from dxq_lightning.data.errors import DataError
    from dxq_lightning.data.synthetic.generator import SyntheticScenes
    from dxq_lightning.data.synthetic.writer import write_kitti_object
    from dxq_lightning.safe_files import sigterm_as_interrupt

    scenes = SyntheticScenes(
        args.frames,
        seed=args.seed,
        image_size=tuple(args.image_size),
        scan=args.scan,
        shadows=args.shadows,
        rig_rotation_deg=args.rig_rotation_deg,
        camera_image=args.camera_image,
        rig=args.rig,
        pixel_budget=args.pixel_budget,
        scene_types=args.scene_types,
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
