"""``dxq fit / validate / test / predict``: Lightning's CLI with the project's defaults and checks.

On top of ``LightningCLI`` (public hooks only): checkpoint callbacks for the best and the last
model, ``--test_after_fit``, the checkpoint given with ``--ckpt_path`` read safely with the
user's model options winning over its hyper-parameters (:mod:`.checkpoint_options`), config
errors (a missing root, an image too small for the network, a batch that cannot fit in memory,
``--model.init_from`` weights of another size) reported before a run starts, and the paper-format
test table printed.
"""

from __future__ import annotations

from typing import Any

from dxq_lightning.cli.checkpoint_options import checkpoint_model_options, reads_a_file
from dxq_lightning.cli.quiet import quiet_lightning
from dxq_lightning.data.errors import DataError

__all__ = ["run_lightning_cli"]

CHECKPOINT_DEFAULTS = {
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
"""The best model on the validation rotation error, and ``last.ckpt`` for resuming."""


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
        weights are tied to, which must agree.
        """

        checkpoint_path: Any = None
        """The subcommand's ``--ckpt_path``, held back while the classes are built (see :meth:`parse_arguments`)."""

        def parse_arguments(self, parser, args) -> None:
            if isinstance(args, (list, tuple)):
                # main() always hands over the whole command line (the console script's sys.argv
                # or a list from Python); Lightning's own parse_arguments does the same parse but
                # warns whenever sys.argv is set too, which under the console script it always is.
                self.config = parser.parse_args(args)
            else:
                super().parse_arguments(parser, args)
            subcommand = self.config.get("subcommand")
            if not subcommand:
                return
            ckpt_path = self.config[subcommand].get("ckpt_path")
            if reads_a_file(ckpt_path):
                explicit = self._explicit_model(parser, args, subcommand)
                try:
                    model = checkpoint_model_options(ckpt_path, explicit)
                except ValueError as err:
                    parser.error(str(err))
                if model is not None:
                    self.config = parser.parse_object({subcommand: {"model": model}}, self.config)
            # The model options are final here. Lightning would next read the checkpoint's
            # hyper-parameters again, over the user's options; the path is held back until the
            # classes are built (before_instantiate_classes hands it back for the weights).
            self.checkpoint_path = ckpt_path
            self.config[subcommand]["ckpt_path"] = None

        @staticmethod
        def _explicit_model(parser, args, subcommand: str) -> dict[str, Any]:
            """The ``--model.*`` options the user gave (command line and configs), without the defaults."""
            if not (args is None or isinstance(args, (list, tuple))):
                return {}
            explicit = parser.parse_args(args, defaults=False)
            model = explicit[subcommand].get("model")
            return model.as_dict() if hasattr(model, "as_dict") else dict(model or {})

        def before_instantiate_classes(self) -> None:
            subcommand = self.config.get("subcommand")
            if not subcommand:
                return
            section = self.config[subcommand]
            section["ckpt_path"] = self.checkpoint_path
            if "weights_only" in section and section["weights_only"] is None:
                section["weights_only"] = True  # explicit, so no environment variable turns it off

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
            parser.set_defaults(CHECKPOINT_DEFAULTS)
            parser.add_lightning_class_args(LearningRateMonitor, "lr_monitor")
            parser.add_lightning_class_args(PredictionWriter, "prediction_writer")

        def instantiate_classes(self) -> None:
            # A root that does not exist or an image size not divisible by 8 is a config error:
            # report it like jsonargparse reports an unknown key, without a traceback.
            try:
                super().instantiate_classes()
                install_checked_io(self.trainer)  # every checkpoint Lightning reads is checked first
                self.check_model_against_data()
            except (ValueError, DataError) as err:
                self.parser.error(str(err))
            self.drop_lr_monitor_without_logger()
            self.warn_of_slow_bfloat16()

        def warn_of_slow_bfloat16(self) -> None:
            """bf16-mixed on a CPU without bfloat16 kernels is many times slower than float32: say so at the start."""
            from lightning.pytorch.utilities import rank_zero_warn

            from dxq_lightning.precision import slow_bfloat16_message

            precision = str(self.trainer.precision)
            if "bf16" not in precision:
                return
            message = slow_bfloat16_message(f"--trainer.precision {precision}", self.trainer.strategy.root_device.type)
            if message:
                rank_zero_warn(message)

        def drop_lr_monitor_without_logger(self) -> None:
            """``--trainer.logger false`` is a valid choice: a run without a logger has no learning-rate
            curve to write, so the monitor is dropped instead of failing the run at its start."""
            trainer = getattr(self, "trainer", None)
            if trainer is not None and not trainer.loggers:
                trainer.callbacks[:] = [c for c in trainer.callbacks if not isinstance(c, LearningRateMonitor)]

        def check_model_against_data(self) -> None:
            """Errors that would otherwise end a started run: image size, memory, ``init_from`` weights."""
            from dxq_lightning.calibration.memory import check_batch_fits
            from dxq_lightning.training.checkpoints import load_network_weights

            smallest = self.model.net.smallest_input
            size = getattr(self.datamodule, "image_size", None)
            if size is not None and min(size) < smallest:
                raise ValueError(
                    f"data.image_size {list(size)}: the model needs both sides to be at least {smallest} "
                    "(its correlation pyramid would vanish)"
                )
            batch = getattr(self.datamodule, "batch_size", None)
            if size is not None and batch:
                check_batch_fits(tuple(size), int(batch), self.model.net, self.trainer.strategy.root_device)
            init_from = self.model.hparams.get("init_from")
            if self.subcommand == "fit" and init_from:
                try:
                    load_network_weights(self.model, init_from)
                except ValueError as err:
                    raise ValueError(f"model.init_from {err}") from None

        def after_fit(self) -> None:
            if not self.config[self.subcommand].get("test_after_fit"):
                return
            ckpt = "best" if getattr(self.trainer.checkpoint_callback, "best_model_path", "") else None
            self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path=ckpt)
            self.print_test_report()

        def after_test(self) -> None:
            self.print_test_report()

        def print_test_report(self) -> None:
            """The paper-format table of the last test, and where its files are (rank 0 only)."""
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
    with quiet_lightning():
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
