"""``dxq calibrate``: a better extrinsic for a drifted rig from a trained DXQ-Net, and reasons to trust it.

    dxq calibrate --ckpt_path MODEL.ckpt --data DATA --out DIR
                  [--initial EXTRINSIC | --perturb TX TY TZ ROLL PITCH YAW]
                  [--frames N] [--iterations K] [--image_size H W] [--config FILE] ...

The command line of :func:`dxq_lightning.calibration.calibrate` (the steps are described there):
it parses the options, runs the calibration, prints its summary and turns bad input into exit
code 2 with one line naming the file or option (a bad frame is reported and skipped). A result
that fails its quality check exits with code 3 (:data:`EXIT_FAILED`), its diagnostics written.
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
from collections.abc import Sequence
from typing import Any, Literal, Optional

from dxq_lightning.cli.options import ToolParser, on_off

__all__ = ["EXIT_FAILED", "build_parser", "calibrate_main"]

MAX_THREADS = 1024

EXIT_FAILED = 3
"""Exit code of a run whose result failed its quality check (diagnostics written, no calibration)."""


def build_parser() -> ToolParser:
    from dxq_lightning.calibration.direct.calibrate_round import METHODS
    from dxq_lightning.calibration.direct.refine import ESTIMATES
    from dxq_lightning.calibration.pipeline import PRECISIONS
    from dxq_lightning.data.layout import LAYOUTS

    p = ToolParser(
        "dxq calibrate",
        "Calibrate a LiDAR-camera rig with a trained DXQ-Net checkpoint.",
        "dxq calibrate --ckpt_path model.ckpt --data my_rig --out calib_out --iterations 2",
    )
    p.option("ckpt_path", "ckpt", hyphen=False, type=str, help="trained DXQ-Net checkpoint (.ckpt); --method mi needs none")
    p.option(
        "method", type=Optional[Literal[METHODS]],
        help="dxq: the trained model; mi: direct mutual-information + depth-edge refinement, no model; "
        "dxq+mi: the model, then the direct refinement from its result (default: dxq with --ckpt_path, else mi)",
    )  # fmt: skip
    p.option(
        "estimate", type=Literal[ESTIMATES], default="all",
        help="direct refinement: all 6 axes, or rotation only keeping the start's translation (default: all)",
    )  # fmt: skip
    p.option(
        "data", type=str,
        help="rig folder (images/, points/, calib.yaml) or a KITTI dataset folder (KITTI raw: its root, a date "
        "folder such as .../2011_09_26 or a drive folder such as .../2011_09_26_drive_0005_sync); required",
    )  # fmt: skip
    p.option("out", type=str, help="output folder (written in full at the end, or not at all); required")
    p.option("overwrite", action="store_true", help="replace a non-empty --out folder")
    start = p.add_mutually_exclusive_group()
    p.option("initial", group=start, type=str, help="extrinsic to start from: YAML/JSON 4x4 or KITTI "
             "calib file (default: the data's own calibration)")  # fmt: skip
    p.option(
        "perturb", group=start, nargs=6, type=float, metavar=("TX", "TY", "TZ", "ROLL", "PITCH", "YAW"),
        help="start from the data's own calibration T moved by dT (metres, degrees): T @ inv(dT); "
        "T is then the ground truth",
    )  # fmt: skip
    p.option("ground_truth", type=str, help="reference extrinsic for errors (YAML/JSON 4x4 or KITTI calib file)")
    p.option("kind", type=Literal[("auto", *LAYOUTS)], default="auto",
             help="data layout (default: auto, detected from the folder)")  # fmt: skip
    p.option("camera", type=str, help="camera folder (KITTI: image_2 / image_02 / image_00 ...)")
    p.option("date", type=str, help="kitti_raw: recording date, e.g. 2011_09_26 (default: the only one)")
    p.option("drive", type=str, help="kitti_raw: drive number, e.g. 0005 (default: the only one)")
    p.option("sequence", nargs="+", type=str, help="kitti_odometry / kitti360: sequence(s) (default: the only one)")
    p.option("split", type=str, default="training", help="kitti_object: split folder (default: training)")
    p.option("velodyne", type=str, default="velodyne", help="kitti_object: velodyne (default) or velodyne_reduced")
    p.option("frames", type=Optional[int], help="use N frames spread evenly over the data (default: all)")
    p.option("iterations", type=int, default=1, help="rounds K: re-run every frame from the aggregate K-1 times (default: 1)")
    p.option("image_size", nargs=2, type=int, metavar=("H", "W"),
             help="network input size, multiples of 8 (default: the training size, else the frame size "
             "rounded down to multiples of 8)")  # fmt: skip
    p.option("batch_size", type=int, default=4, help="frames per network call (default: 4)")
    p.option(
        "memory_limit_gb", type=Optional[float],
        help="memory the network may use (default: what the device has available); a larger estimate "
        "lowers --batch_size, then switches to the on-demand correlation, else stops",
    )  # fmt: skip
    p.option("min_points", type=int, default=500, help="skip frames with fewer LiDAR points in view (default: 500)")
    p.option("max_points", type=Optional[int], help="cap on LiDAR points per frame (random subset)")
    p.option("overlays", type=int, default=3, help="frames drawn in the report (default: 3)")
    p.option("device", type=str, default="auto", help="cpu, cuda, cuda:1 ... (default: auto, cuda when available)")
    p.option(
        "flip_averaging", type=on_off, metavar="{on,off}",
        help="also run the network on the left-right mirrored inputs and fuse the two flows (twice the "
        "network's time; default: the checkpoint's setting)",
    )  # fmt: skip
    p.option(
        "precision", type=str, default=PRECISIONS[0], metavar="{" + ",".join(PRECISIONS) + "}",
        help="the network's arithmetic: 32-true (default) or bf16-mixed (bfloat16 for the network's layers, "
        "faster on CPUs with bf16 instructions; the projection and the pose layer stay in float32 / float64)",
    )  # fmt: skip
    p.option("threads", type=Optional[int], help="CPU threads for torch (default: torch's choice)")
    p.option("progress", type=bool, default=True, help="show a progress bar (default: true)")
    p.option("verbose", action="store_true", help="also print the wall time of each phase of the run")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.renamed.append(("--no-progress", "--progress false"))
    p.option(
        "image_check_frames", type=int, default=16,
        help="frames of the image-swap check: round 1 again with another frame's camera image, which "
        "should change the result (default: 16; 0 turns the check off)",
    )  # fmt: skip
    q = p.add_argument_group("quality", "the verdict ok / uncertain / failed (docs/calibrate.md, 'The verdict')")
    p.option(
        "max_correction", group=q, nargs=2, type=float, metavar=("METRES", "DEGREES"), default=[0.15, 7.5],
        help="how far the start may be off, per axis: a frame or a result that moves further is refused "
        "(default: 0.15 7.5, the training range +-10 cm / +-5 deg plus a margin)",
    )  # fmt: skip
    p.option(
        "accuracy", group=q, nargs=2, type=float, metavar=("CM", "DEGREES"), default=[5.0, 1.0],
        help="the accuracy you need: wider 95 % half-widths make the result uncertain (default: 5 1)",
    )  # fmt: skip
    p.option("min_frames", group=q, type=int, default=3,
             help="fewer usable frames make the result uncertain (default: 3)")  # fmt: skip
    p.option(
        "start_check", group=q, type=on_off, metavar="{on,off}", default=True,
        help="run the method again on up to 8 frames from a second start, half the --max_correction away "
        "(default: on; off saves the time and leaves the result at best uncertain)",
    )  # fmt: skip
    return p


def _warn(message: str) -> None:
    sys.stderr.write(f"dxq calibrate: warning: {message}\n")


def run(args: Any, argv: Sequence[str]) -> dict[str, Any]:
    """The calibration of parsed ``args``; its summary. Raises ``CalibrateError`` / ``DataError`` on bad input."""
    from dxq_lightning.calibration.errors import CalibrateError
    from dxq_lightning.calibration.pipeline import CalibrateOptions, calibrate

    if args.threads is not None and not 1 <= args.threads <= MAX_THREADS:
        raise CalibrateError(f"--threads {args.threads}: must be from 1 to {MAX_THREADS}")
    for required in ("data", "out"):
        if not args.get(required):
            raise CalibrateError(f"--{required} is required")
    if args.initial is not None and args.perturb is not None:
        raise CalibrateError("--initial and --perturb are two starts: give one")
    passed = {f.name for f in dataclasses.fields(CalibrateOptions)} - {"data", "out", "ckpt", "progress", "command"}
    options = {name: args[name] for name in passed if name in args}
    command = "dxq calibrate " + " ".join(shlex.quote(a) for a in argv)
    result = calibrate(
        args.data, args.out, args.ckpt_path, warn=_warn, progress=args.progress, command=command, **options
    )
    return result.summary


def calibrate_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dxq calibrate``; the exit code: 0 ok or uncertain, 2 bad input, 3 failed, 130 interrupted."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parsed = build_parser().parse_or_exit_code(argv)
    if isinstance(parsed, int):
        return parsed
    args = parsed

    import torch

    from dxq_lightning.calibration.errors import CalibrateError
    from dxq_lightning.calibration.outputs import summary_lines
    from dxq_lightning.calibration.phase_times import phase_line
    from dxq_lightning.data.errors import DataError
    from dxq_lightning.safe_files import sigterm_as_interrupt

    threads = torch.get_num_threads()
    try:
        if args.threads is not None and 1 <= args.threads <= MAX_THREADS:
            torch.set_num_threads(args.threads)
        with sigterm_as_interrupt():  # SIGTERM cleans up like Ctrl-C: no hidden .partial-* folder left
            summary = run(args, argv)
    except (CalibrateError, DataError) as err:
        sys.stderr.write(f"dxq calibrate: error: {err}\n")
        return 2
    except OSError as err:  # e.g. the disk filled up or --out turned read-only while writing
        where = err.filename or args.out
        message = f"{where}: {err.strerror or err}; --out {args.out} left as it was"
        sys.stderr.write(f"dxq calibrate: error: {message}\n")
        return 2
    except KeyboardInterrupt as err:
        sys.stderr.write(f"dxq calibrate: interrupted; --out {args.out} left as it was\n")
        return getattr(err, "exit_code", 130)
    finally:
        torch.set_num_threads(threads)  # calibrate_main may be called from a longer-lived process
    print("\n".join(summary_lines(summary)))
    if args.verbose and summary.phase_seconds:
        sys.stderr.write(f"dxq calibrate: time: {phase_line(summary.phase_seconds)}\n")
    return EXIT_FAILED if (summary.get("quality") or {}).get("verdict") == "failed" else 0
