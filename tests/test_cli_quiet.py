"""A `dxq` run prints none of Lightning's avoidable noise, and what is silenced is silenced narrowly."""

from __future__ import annotations

import logging
import sys
import warnings

import pytest
from cli_helpers import synthetic_data, tiny_config, write_config

from dxq_lightning.cli import main
from dxq_lightning.cli.quiet import LITLOGGER_TIP, quiet_lightning

NOISE = (
    "LightningCLI's args parameter",
    "`isinstance(treespec, LeafSpec)` is deprecated",
    "`on_after_batch_transfer`",
    LITLOGGER_TIP,
)


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_a_dxq_fit_shows_none_of_the_noise_but_lightnings_other_messages(tmp_path, monkeypatch):
    cfg = tiny_config(tmp_path / "run", synthetic_data(num_train=2, num_eval=2))
    cfg["trainer"]["max_steps"] = 1
    path = write_config(tmp_path / "tiny.yaml", cfg)
    monkeypatch.setattr(sys, "argv", ["dxq", "fit", "--config", str(path)])  # as the console script
    records = _Records()
    lightning_logger = logging.getLogger("lightning.pytorch")
    lightning_logger.addHandler(records)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert main() == 0
    finally:
        lightning_logger.removeHandler(records)
    shown = [str(w.message) for w in caught] + records.messages
    for noise in NOISE:
        assert not [m for m in shown if noise in m], noise
    assert any("`Trainer.fit` stopped" in m for m in records.messages)  # Lightning's own info still shows


def test_only_the_exact_messages_from_their_own_sources_are_dropped():
    records = _Records()
    other = logging.getLogger("lightning.pytorch.other")
    tip_logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    for logger in (other, tip_logger):
        logger.addHandler(records)
    try:
        with quiet_lightning():
            with pytest.warns(FutureWarning, match="LeafSpec"):  # the same text from elsewhere shows
                warnings.warn("`isinstance(treespec, LeafSpec)` is deprecated", FutureWarning)
            tip_logger.info(LITLOGGER_TIP + " ...")
            tip_logger.info("Seed set to 0")
            other.info(LITLOGGER_TIP + " from another logger")
        tip_logger.info(LITLOGGER_TIP + " after the run")
    finally:
        for logger in (other, tip_logger):
            logger.removeHandler(records)
    assert records.messages == [
        "Seed set to 0",
        LITLOGGER_TIP + " from another logger",
        LITLOGGER_TIP + " after the run",
    ]
