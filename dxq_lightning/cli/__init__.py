"""The ``dxq`` command line: Lightning's training commands and the project's own tools.

    dxq fit       --config configs/synthetic_cpu.yaml            train (and, with --test_after_fit, test)
    dxq validate  --config ... --ckpt_path CKPT                   validation metrics
    dxq test      --config ... --ckpt_path CKPT                   paper-format tables, per-frame CSV
    dxq predict   --config ... --ckpt_path CKPT                   per-frame T_pred -> predictions.csv
    dxq calibrate --ckpt_path CKPT --data DIR --out DIR           calibrate a rig from a trained model
    dxq make-synthetic --out DIR --frames N                       procedural scenes in the KITTI object layout
    dxq export-checkpoint SRC DST                                 weights + hyper-parameters only (a release)

``dxq <command> --help`` shows every option, ``--config FILE`` reads them from YAML and
``--print_config`` shows the resolved YAML. One module per job: :mod:`.lightning_cli` (the four
Lightning commands), :mod:`.calibrate`, :mod:`.make_synthetic`, :mod:`.export`, and the shared
parts (:mod:`.options`, :mod:`.errors`, :mod:`.threads`, :mod:`.quiet`, :mod:`.warning_lines`).
"""

from __future__ import annotations

import sys
from argparse import ArgumentError

__all__ = ["COMMANDS", "main"]

LIGHTNING_COMMANDS = {
    "fit": "train a model (with --test_after_fit, test the best checkpoint after)",
    "validate": "validation metrics of a checkpoint (--ckpt_path)",
    "test": "paper-format test tables and per-frame CSV of a checkpoint (--ckpt_path)",
    "predict": "per-frame predicted extrinsics of a checkpoint -> predictions.csv",
}
TOOLS = {
    "calibrate": ("dxq_lightning.cli.calibrate", "calibrate_main", "calibrate a rig from a trained model (or mi)"),
    "make-synthetic": (
        "dxq_lightning.cli.make_synthetic", "make_synthetic_main", "write procedural scenes in the KITTI object layout"
    ),
    "export-checkpoint": ("dxq_lightning.cli.export", "export_main", "weights + hyper-parameters only (a release)"),
}  # fmt: skip
COMMANDS = {**LIGHTNING_COMMANDS, **{name: summary for name, (_, _, summary) in TOOLS.items()}}
"""Every ``dxq`` subcommand and what it does, as ``dxq --help`` lists them."""


def overview() -> str:
    """The text of ``dxq --help``: every subcommand."""
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {summary}" for name, summary in COMMANDS.items())
    return (
        "usage: dxq <command> [options]\n\n"
        "Targetless LiDAR-camera calibration with DXQ-Net.\n\n"
        f"commands:\n{rows}\n\n"
        "dxq <command> --help shows its options; every command takes --config FILE and --print_config.\n"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dxq`` console script; returns the exit code (docs/reliability.md)."""
    from dxq_lightning.cli.warning_lines import one_line_warnings

    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_warnings(f"dxq {next((a for a in argv if not a.startswith('-')), '')}".rstrip()):
        return _main(argv)


def _main(argv: list[str]) -> int:
    from dxq_lightning.cli.errors import check_config_files, one_line_error
    from dxq_lightning.cli.threads import configure_threads
    from dxq_lightning.data.errors import DataError

    if not argv or argv[0] in ("-h", "--help"):
        (sys.stdout if argv else sys.stderr).write(overview())
        return 0 if argv else 2
    if not argv[0].startswith("-") and argv[0] not in COMMANDS:
        sys.stderr.write(f"dxq: error: unknown command {argv[0]!r}; the commands: {', '.join(COMMANDS)}\n")
        return 2
    try:
        configure_threads()
    except ValueError as err:
        sys.stderr.write(f"dxq: error: {err}\n")
        return 2
    if argv[0] in TOOLS:
        module_name, function, _ = TOOLS[argv[0]]
        module = __import__(module_name, fromlist=[function])
        return int(getattr(module, function)(argv[1:]) or 0)
    from dxq_lightning.cli.lightning_cli import run_lightning_cli

    subcommand = next((a for a in argv if not a.startswith("-")), "")
    try:
        check_config_files(argv)
    except DataError as err:
        sys.stderr.write(f"dxq {subcommand}: error: {err}\n")
        return 2
    try:
        run_lightning_cli(argv)
    except ArgumentError as err:  # a bad option or config: one line, no usage text
        message = one_line_error(str(err))
        sys.stderr.write(f"dxq {subcommand}: error: {message} (dxq {subcommand} --help lists the options)\n")
        return 2
    except DataError as err:  # a bad file: say which, not where in our code
        sys.stderr.write(f"dxq {subcommand}: error: {err}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"dxq {subcommand}: interrupted\n")
        return 130
    return 0
