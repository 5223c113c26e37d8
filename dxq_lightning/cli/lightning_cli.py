"""The ``dxq`` command line: a LightningCLI plus the project's own tools.

    dxq fit       --config configs/synthetic_cpu.yaml       train (and, with --test_after_fit, test)
    dxq validate  --config ... --ckpt_path CKPT              validation metrics
    dxq test      --config ... --ckpt_path CKPT              paper-format tables, per-frame CSV
    dxq predict   --config ... --ckpt_path CKPT              per-frame T_pred -> predictions.csv
    dxq make-synthetic --out DIR --frames N ...              procedural scenes in the KITTI object layout
    dxq calibrate --ckpt CKPT --data DIR --initial T --out DIR   calibrate a rig from a trained model
    dxq export-checkpoint SRC DST                            weights + hyper-parameters only (a release)

``dxq <command> --help`` shows every option; ``--print_config`` shows the resolved YAML.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
import time
import warnings
from argparse import ArgumentError
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from dxq_lightning.data.errors import DataError

logger = logging.getLogger(__name__)

TOOLS = {
    "make-synthetic": ("dxq_lightning.data.synthetic.cli", "make_synthetic_main"),
    "calibrate": ("dxq_lightning.calibration.cli", "calibrate_main"),
    "export-checkpoint": ("dxq_lightning.training.checkpoints", "export_main"),
}

WEIGHT_OPTIONS = ("size", "size_config", "radius", "context_input", "encoder_init", "depth_dilation")
"""Model options the trained weights are tied to: with ``--ckpt_path`` they must match the checkpoint.

Every other ``--model.*`` option given on the command line or in a config (the pose solver, the
gate, Gauss-Newton iterations, the prior, GRU iterations, the correlation mode ...) overrides
the checkpoint's hyper-parameters.
"""

LIGHTNING_CKPT_ALIASES = ("best", "last", "hpc")
"""``--ckpt_path`` values Lightning resolves itself (no file of that name is read)."""


def _comparable(value: Any) -> str:
    """A canonical text of a hyper-parameter (tuples and lists alike, ``None`` and ``{}`` alike)."""
    return json.dumps(value or None, sort_keys=True, default=str)


def merge_checkpoint_hparams(
    checkpoint_hparams: dict[str, Any], explicit: dict[str, Any], ckpt_path: str | Path
) -> dict[str, Any]:
    """The model options of a run from a checkpoint: its hyper-parameters, overridden by ``explicit``.

    Args:
        checkpoint_hparams: the checkpoint's ``hyper_parameters``.
        explicit: the ``--model.*`` options the user gave (command line and configs, no defaults).
        ckpt_path: the checkpoint, for the message.

    Raises:
        ValueError: an explicit option of :data:`WEIGHT_OPTIONS` differs from the checkpoint's.
    """
    conflicts = [
        f"model.{key} {explicit[key]!r} (the checkpoint has {checkpoint_hparams[key]!r})"
        for key in WEIGHT_OPTIONS
        if key in explicit
        and key in checkpoint_hparams
        and _comparable(explicit[key]) != _comparable(checkpoint_hparams[key])
    ]
    if conflicts:
        raise ValueError(
            f"--ckpt_path {ckpt_path}: {'; '.join(conflicts)} contradicts the trained weights; "
            "drop the option or set it to the checkpoint's value"
        )
    return {**checkpoint_hparams, **explicit}


def _lightning_cli_class():
    from lightning.pytorch.callbacks import LearningRateMonitor
    from lightning.pytorch.cli import LightningCLI

    from dxq_lightning.training.callbacks import LastCheckpoint, PredictionWriter
    from dxq_lightning.training.confined import ModelCheckpoint, install_checked_io

    class DXQLightningCLI(LightningCLI):
        """LightningCLI with DXQ-Net defaults, fail-fast config errors and printed test tables.

        With ``--ckpt_path`` the checkpoint is first read with ``weights_only=True`` (a file that
        would run code is refused), and the ``--model.*`` options the user gave win over the
        checkpoint's hyper-parameters (Lightning's own order is the reverse), except those the
        weights are tied to (:data:`WEIGHT_OPTIONS`), which must agree.
        """

        def parse_arguments(self, parser, args) -> None:
            if isinstance(args, (list, tuple)):
                # main() always hands over the whole command line (the console script's sys.argv
                # or a list from Python); Lightning's own parse_arguments does the same parse but
                # warns whenever sys.argv is set too, which under the console script it always is.
                self.config = parser.parse_args(args)
            else:
                super().parse_arguments(parser, args)
            # What the user gave (command line and configs), without the defaults.
            self.explicit_model: dict[str, Any] = {}
            subcommand = self.config.get("subcommand")
            if subcommand and (args is None or isinstance(args, (list, tuple))):
                explicit = parser.parse_args(args, defaults=False)
                model = explicit[subcommand].get("model")
                self.explicit_model = model.as_dict() if hasattr(model, "as_dict") else dict(model or {})

        def _parse_ckpt_path(self) -> None:
            from dxq_lightning.model.checkpoint import read_checkpoint
            from dxq_lightning.training.hparams_check import check_hyper_parameters

            subcommand = self.config.get("subcommand")
            ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
            name = str(ckpt_path or "")
            if not name or name in LIGHTNING_CKPT_ALIASES or name.startswith("registry"):
                return
            try:
                checkpoint = read_checkpoint(ckpt_path)
                hparams = dict(checkpoint.get("hyper_parameters") or {})
                hparams.pop("_instantiator", None)
                check_hyper_parameters(hparams, str(ckpt_path))
                if not hparams:
                    return
                merged = merge_checkpoint_hparams(hparams, self.explicit_model, ckpt_path)
            except ValueError as err:
                message = str(err)
                self.parser.error(message if message.startswith("--ckpt_path") else f"--ckpt_path {message}")
            self.config = self.parser.parse_object({subcommand: {"model": merged}}, self.config)

        def _prepare_subcommand_kwargs(self, subcommand: str) -> dict[str, Any]:
            kwargs = super()._prepare_subcommand_kwargs(subcommand)
            if "weights_only" in kwargs and kwargs["weights_only"] is None:
                kwargs["weights_only"] = True  # explicit, so no environment variable turns it off
            return kwargs

        def add_arguments_to_parser(self, parser) -> None:
            parser.add_argument(
                "--test_after_fit",
                type=bool,
                default=False,
                help="after fit, run test with the best checkpoint and print the paper-format table",
            )
            # The best model on the validation rotation error ...
            parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
            # ... and last.ckpt after every epoch (or every_n_train_steps) and at the end of the run,
            # for resuming. (Lightning 2.6's save_last only refreshes last.ckpt when a new best was
            # saved, which loses the latest epochs.)
            parser.add_lightning_class_args(LastCheckpoint, "last_checkpoint")
            parser.set_defaults(
                {
                    "checkpoint.monitor": "val_E_r_mean",
                    "checkpoint.mode": "min",
                    "checkpoint.save_top_k": 1,
                    "checkpoint.filename": "best-epoch{epoch:03d}-step{step:06d}-Er{val_E_r_mean:.4f}",
                    "checkpoint.auto_insert_metric_name": False,
                    "last_checkpoint.monitor": None,
                    "last_checkpoint.save_top_k": 1,
                    "last_checkpoint.filename": "last",
                    "last_checkpoint.enable_version_counter": False,
                }
            )
            parser.add_lightning_class_args(LearningRateMonitor, "lr_monitor")
            parser.add_lightning_class_args(PredictionWriter, "prediction_writer")

        def instantiate_classes(self) -> None:
            # A root that does not exist or an image size not divisible by 8 is a config error:
            # report it like jsonargparse reports an unknown key, without a traceback.
            try:
                super().instantiate_classes()
                install_checked_io(self.trainer)  # every checkpoint Lightning reads is checked first
                self._check_model_against_data()
            except (ValueError, DataError) as err:
                self.parser.error(str(err))
            self._drop_lr_monitor_without_logger()

        def _drop_lr_monitor_without_logger(self) -> None:
            """``--trainer.logger false`` is a valid choice: a run without a logger has no learning-rate
            curve to write, so the monitor is dropped instead of failing the run at its start."""
            from lightning.pytorch.callbacks import LearningRateMonitor

            trainer = getattr(self, "trainer", None)
            if trainer is not None and not trainer.loggers:
                trainer.callbacks[:] = [c for c in trainer.callbacks if not isinstance(c, LearningRateMonitor)]

        def _check_model_against_data(self) -> None:
            """Errors that would otherwise end a started run: image size, ``init_from`` weights."""
            from dxq_lightning.training.checkpoints import load_network_weights

            smallest = self.model.net.smallest_input
            size = getattr(self.datamodule, "image_size", None)
            if size is not None and min(size) < smallest:
                raise ValueError(
                    f"data.image_size {list(size)}: the model needs both sides to be at least {smallest} "
                    "(its correlation pyramid would vanish)"
                )
            self._check_memory(size)
            init_from = self.model.hparams.get("init_from")
            if self.subcommand == "fit" and init_from:
                try:
                    load_network_weights(self.model, init_from)
                except ValueError as err:
                    raise ValueError(f"model.init_from {err}") from None

        def _check_memory(self, size) -> None:
            from dxq_lightning.calibration.memory import check_batch_fits

            batch = getattr(self.datamodule, "batch_size", None)
            if size is not None and batch:
                check_batch_fits(tuple(size), int(batch), self.model.net, self.trainer.strategy.root_device)

        def after_fit(self) -> None:
            if not self.config[self.subcommand].get("test_after_fit"):
                return
            ckpt = "best" if getattr(self.trainer.checkpoint_callback, "best_model_path", "") else None
            self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path=ckpt)
            self._print_report()

        def after_test(self) -> None:
            self._print_report()

        def _print_report(self) -> None:
            # After test the DDP process group is gone: no collectives (trainer.log_dir) here.
            report = getattr(self.model, "test_report", None)
            out_dir = getattr(self.model, "test_report_dir", None)
            if report is not None and self.trainer.is_global_zero:
                print(
                    f"\n{report.render()}\n\nwritten to {out_dir}/ (test_results.md, test_frames.csv, uncertainty_fit.json)"
                )

    return DXQLightningCLI


def run_lightning_cli(args: list[str] | None = None, run: bool = True) -> Any:
    """Run (or, with ``run=False``, only build) the LightningCLI on ``args``."""
    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.training.module import DXQNetModule

    cli_class = _lightning_cli_class()
    with _quiet_lightning():
        return cli_class(
            DXQNetModule,
            DXQDataModule,
            args=args,
            run=run,
            seed_everything_default=0,
            save_config_kwargs={"overwrite": True},
            auto_configure_optimizers=False,
            parser_kwargs={"prog": "dxq", "exit_on_error": False},
        )


LITLOGGER_TIP = "💡 Tip: For seamless cloud logging"
"""Start of the advert Lightning logs at INFO every time a Trainer sets up its loggers."""

PYTREE_DEPRECATION = r"`isinstance\(treespec, LeafSpec\)` is deprecated"
"""The FutureWarning recent torch (2.13 here) raises when Lightning's own ``_pytree`` builds a ``LeafSpec``."""


class _DropLitLoggerTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(LITLOGGER_TIP)


@contextmanager
def _quiet_lightning() -> Iterator[None]:
    """Silence the two messages of Lightning's own making that no option of ours can avoid, for one run.

    Both come from inside Lightning 2.6 and nothing a user or this project passes turns them off:
    the litlogger tip is logged whenever no ``LitLogger`` is among the loggers, and the pytree
    deprecation comes from Lightning wrapping every dataloader in a tree with torch's deprecated
    ``LeafSpec``. Exactly these two are dropped, on the one logger and the one module that emit
    them, while the CLI runs; every other message and warning still shows.
    """
    tip_logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    tip_filter = _DropLitLoggerTip()
    tip_logger.addFilter(tip_filter)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore",
                message=PYTREE_DEPRECATION,
                category=FutureWarning,
                module=r"lightning\.pytorch\.utilities\._pytree",
            )
            yield
    finally:
        tip_logger.removeFilter(tip_filter)


PARSER_KEY = re.compile(r'Parser key "([^"]+)":(.*)')
UNION_NOISE = ("Does not validate", "Subtypes:", "Errors:", "- ", "Given value")


def one_line_error(message: str) -> str:
    """jsonargparse's multi-line error as one line: ``full.key: what is wrong``.

    A nested error (a value inside a union such as ``data.train``) reads
    ``Parser key "data.train": ... Parser key "kind": Expected ...``; the keys are joined.
    """
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    keys: list[str] = []
    for line in lines:
        match = PARSER_KEY.fullmatch(line)
        if match:
            key = match.group(1)
            keys.append(key if not keys or key.startswith(keys[-1] + ".") else f"{keys[-1]}.{key}")
            if match.group(2).strip():
                return f"{keys[-1]}: {match.group(2).strip()}"
        elif keys and not line.startswith(UNION_NOISE):
            return f"{keys[-1]}: {line}"
    return " ".join(lines)


def config_files(argv: list[str]) -> list[str]:
    """The files of every ``--config`` / ``-c`` in ``argv``, in order."""
    files = []
    for i, arg in enumerate(argv):
        if arg in ("--config", "-c") and i + 1 < len(argv):
            files.append(argv[i + 1])
        elif arg.startswith("--config="):
            files.append(arg.split("=", 1)[1])
    return files


def check_config_files(argv: list[str]) -> None:
    """Raise ``DataError`` naming the first ``--config`` file that is not readable YAML.

    jsonargparse's own message does not say which of several stacked configs is broken.
    """
    from dxq_lightning.safe_yaml import load_yaml_file

    for name in config_files(argv):
        path = Path(name)
        if not path.is_file():
            continue  # jsonargparse names a missing file itself
        try:
            load_yaml_file(path, "a --config file")  # bounded: no alias bomb, no deep nesting
        except DataError as err:
            raise DataError(path, f"--config: {err.problem}") from None


def busy_cores(interval: float = 0.1) -> float | None:
    """Cores other processes keep busy now: the machine's non-idle CPU time over ``interval``
    seconds, from ``/proc/stat`` (None where there is none). Unlike the load average it does not
    remember a job that ended a minute ago."""

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields[:8]), idle  # user .. steal; guest time is already in user

    try:
        total0, idle0 = sample()
        time.sleep(interval)
        total1, idle1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    elapsed = total1 - total0
    if elapsed <= 0:
        return None
    return (os.cpu_count() or 1) * (elapsed - (idle1 - idle0)) / elapsed


def default_torch_threads(cores: int | None = None, load: float | None = None) -> int:
    """Torch threads for a ``dxq`` command when the user has chosen none: the idle cores.

    ``cores`` minus the cores other processes keep busy (rounded), at least 1. Oversubscribed
    cores make every parallel op wait for a descheduled thread: a training step of the main job
    beside one busy process took 3.1x longer with 2 threads than with 1 on a 2-core machine
    (BENCHMARKS.md, ``benchmarks/bench_threads.py``).

    Args:
        cores: usable CPU cores (default: this process's affinity, else ``os.cpu_count()``).
        load: busy cores (default: :func:`busy_cores`, else the 1-minute load average; where
            neither exists, the machine is taken as idle).
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if load is None:
        load = busy_cores()
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
    return max(1, min(int(cores), int(cores) - int(round(load))))


def configure_threads(environ: dict[str, str] | None = None) -> int | None:
    """Set torch's thread count from ``DXQ_THREADS``, else :func:`default_torch_threads`.

    Leaves torch alone when ``OMP_NUM_THREADS`` is set (torch already follows it). Returns the
    count set, or None. A ``DXQ_THREADS`` that is not a positive integer raises ``ValueError``.
    """
    environ = os.environ if environ is None else environ
    chosen = environ.get("DXQ_THREADS")
    if chosen is None and "OMP_NUM_THREADS" in environ:
        return None
    if chosen is not None:
        if not chosen.strip().isdigit() or int(chosen) < 1:
            raise ValueError(f"DXQ_THREADS must be a positive integer, got {chosen!r}")
        threads = int(chosen)
    else:
        threads = default_torch_threads()
    import torch

    torch.set_num_threads(threads)
    logger.info("torch threads: %d (DXQ_THREADS or OMP_NUM_THREADS choose another count)", threads)
    return threads


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dxq`` console script."""
    from dxq_lightning.cli_warnings import one_line_warnings

    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_warnings(f"dxq {next((a for a in argv if not a.startswith('-')), '')}".rstrip()):
        return _main(argv)


def _main(argv: list[str]) -> int:
    try:
        configure_threads()
    except ValueError as err:
        sys.stderr.write(f"dxq: error: {err}\n")
        return 2
    if argv and argv[0] in TOOLS:
        module_name, function = TOOLS[argv[0]]
        module = __import__(module_name, fromlist=[function])
        return int(getattr(module, function)(argv[1:]) or 0)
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


if __name__ == "__main__":
    raise SystemExit(main())
