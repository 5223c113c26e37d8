"""Lightning's two unavoidable messages, dropped while a ``dxq`` Lightning command runs."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["LITLOGGER_TIP", "PYTREE_DEPRECATION", "quiet_lightning"]

LITLOGGER_TIP = "💡 Tip: For seamless cloud logging"
"""Start of the advert Lightning logs at INFO every time a Trainer sets up its loggers."""

PYTREE_DEPRECATION = r"`isinstance\(treespec, LeafSpec\)` is deprecated"
"""The FutureWarning recent torch (2.13 here) raises when Lightning's own ``_pytree`` builds a ``LeafSpec``."""


class _DropLitLoggerTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(LITLOGGER_TIP)


@contextmanager
def quiet_lightning() -> Iterator[None]:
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
