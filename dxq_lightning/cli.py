"""The ``dxq`` command line: a LightningCLI plus the project's own tools.

    dxq fit       --config configs/synthetic_cpu.yaml       train (and, with --test_after_fit, test)
    dxq validate  --config ... --ckpt_path CKPT              validation metrics
    dxq test      --config ... --ckpt_path CKPT              paper-format tables, per-frame CSV
    dxq predict   --config ... --ckpt_path CKPT              per-frame T_pred -> predictions.csv
    dxq make-synthetic --out DIR --frames N ...              procedural scenes in the KITTI object layout
    dxq calibrate --ckpt CKPT --data DIR --initial T --out DIR   calibrate a rig from a trained model

``dxq <command> --help`` shows every option; ``--print_config`` shows the resolved YAML.
"""

from __future__ import annotations

import sys
from typing import Any

from dxq_lightning.data.errors import DataError

TOOLS = {
    "make-synthetic": ("dxq_lightning.data.synthetic.cli", "make_synthetic_main"),
    "calibrate": ("dxq_lightning.calibrate", "calibrate_main"),
}


def _lightning_cli_class():
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI

    from dxq_lightning.callbacks import PredictionWriter

    class DXQLightningCLI(LightningCLI):
        """LightningCLI with DXQ-Net defaults, fail-fast config errors and printed test tables."""

        def add_arguments_to_parser(self, parser) -> None:
            parser.add_argument(
                "--test_after_fit",
                type=bool,
                default=False,
                help="after fit, run test with the best checkpoint and print the paper-format table",
            )
            # The best model on the validation rotation error ...
            parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
            # ... and last.ckpt after every epoch, for resuming. (Lightning 2.6's save_last only
            # refreshes last.ckpt when a new best was saved, which loses the latest epochs.)
            parser.add_lightning_class_args(ModelCheckpoint, "last_checkpoint")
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
            except (ValueError, DataError) as err:
                self.parser.error(str(err))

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
    from dxq_lightning.module import DXQNetModule

    cli_class = _lightning_cli_class()
    return cli_class(
        DXQNetModule,
        DXQDataModule,
        args=args,
        run=run,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
        parser_kwargs={"prog": "dxq"},
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dxq`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in TOOLS:
        module_name, function = TOOLS[argv[0]]
        module = __import__(module_name, fromlist=[function])
        return int(getattr(module, function)(argv[1:]) or 0)
    try:
        run_lightning_cli(argv)
    except DataError as err:  # a bad file met during a run: say which, not where in our code
        sys.stderr.write(f"dxq: error: {err}\n")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
