"""``dxq export-checkpoint SRC DST``: a release checkpoint, weights and hyper-parameters only."""

from __future__ import annotations

import sys
from argparse import SUPPRESS
from collections.abc import Sequence
from pathlib import Path

from dxq_lightning.cli.options import ToolParser
from dxq_lightning.training.weight_dtypes import RELEASE_WEIGHT_DTYPES

__all__ = ["build_parser", "export_main"]


def build_parser() -> ToolParser:
    p = ToolParser(
        "dxq export-checkpoint",
        "Write the weights and hyper-parameters of a training checkpoint (no optimizer state): small, "
        "loadable with torch.load(weights_only=True), for dxq test / calibrate and --model.init_from.",
        "dxq export-checkpoint runs/.../last.ckpt model.ckpt --set inference.refinement_rounds=1",
    )
    # SUPPRESS: a positional left out must not blank the value a --config file gave
    p.add_argument("source", type=str, nargs="?", default=SUPPRESS, help="a checkpoint written by dxq fit")
    p.add_argument("target", type=str, nargs="?", default=SUPPRESS, help="the file to write")
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE",
        help="set an (inference) hyper-parameter in the copy, e.g. --set inference.gate_per_axis=true or "
        "--set pose_layer.prior_strength=1 (YAML value; the flat names of earlier releases also work)",
    )  # fmt: skip
    p.add_argument(
        "--weights-dtype", choices=RELEASE_WEIGHT_DTYPES, default="float32",
        help="store the weights as trained (float32) or rounded to float16: half the file, read back as float32",
    )  # fmt: skip
    return p


def export_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dxq export-checkpoint``; the exit code: 0 written, 2 bad input, 130 interrupted."""
    parser = build_parser()
    args = parser.parse_or_exit_code(list(sys.argv[1:] if argv is None else argv))
    if isinstance(args, int):
        return args
    if not (args.get("source") and args.get("target")):
        return parser.usage_error("give the checkpoint to export and the file to write: SRC DST")

    from dxq_lightning.safe_files import sigterm_as_interrupt
    from dxq_lightning.training.checkpoints import export_release_checkpoint, parse_set_options

    source, target = Path(args.source), Path(args.target)
    try:
        updates = parse_set_options(list(args.set or []))
        if target.exists() and not target.is_file():
            raise ValueError(f"{target}: the target is a folder or a device, not a file")
        with sigterm_as_interrupt():
            released = export_release_checkpoint(source, target, updates, args.get("weights_dtype") or "float32")
    except (ValueError, OSError) as err:
        message = f"{err.filename}: {err.strerror}" if isinstance(err, OSError) and err.filename else str(err)
        sys.stderr.write(f"dxq export-checkpoint: error: {message}; {target} left as it was\n")
        return 2
    except KeyboardInterrupt as err:
        sys.stderr.write(f"dxq export-checkpoint: interrupted; {target} left as it was\n")
        return getattr(err, "exit_code", 130)
    size_mb = target.stat().st_size / 1e6
    sys.stdout.write(f"wrote {target} ({size_mb:.1f} MB, step {released.get('global_step', '?')})\n")
    return 0
