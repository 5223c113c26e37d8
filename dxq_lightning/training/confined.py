"""Lightning's checkpoint plumbing, confined: what a resumed checkpoint can make ``dxq fit`` do.

A ``ModelCheckpoint`` restored from a checkpoint deletes its "previous" files when it saves the
next one, and Lightning's own guard compares unresolved paths (``dir/../../elsewhere`` passes) and
removes folders recursively. Here every checkpoint Lightning reads goes through
:func:`~dxq_lightning.model.checkpoint_content.check_checkpoint_content` (one line naming the file
and the key), and a checkpoint callback only ever deletes a ``.ckpt`` file that, symbolic links
resolved, lies inside its own folder.
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from typing import Any

from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.callbacks import ModelCheckpoint as LightningModelCheckpoint

from dxq_lightning.model.checkpoint_content import check_checkpoint_content, path_inside

logger = logging.getLogger(__name__)

__all__ = ["CheckedCheckpointIO", "ConfinedCheckpointMixin", "ModelCheckpoint", "install_checked_io"]


class CheckedCheckpointIO(TorchCheckpointIO):
    """Reads checkpoints with ``weights_only=True`` and refuses content no resume needs."""

    def load_checkpoint(self, path: Any, *args: Any, **kwargs: Any) -> dict[str, Any]:
        kwargs["weights_only"] = True  # whatever the caller or an environment variable asks for
        checkpoint = super().load_checkpoint(path, *args, **kwargs)
        check_checkpoint_content(checkpoint, Path(path))
        return checkpoint


def install_checked_io(trainer) -> None:
    """Make ``trainer`` read checkpoints through :class:`CheckedCheckpointIO` (unless a plugin chose another IO)."""
    strategy = trainer.strategy
    if type(strategy.checkpoint_io) is TorchCheckpointIO:
        strategy.checkpoint_io = CheckedCheckpointIO()


class ConfinedCheckpointMixin:
    """A ``ModelCheckpoint`` that deletes nothing outside its own folder, whatever its restored state says."""

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        # A resumed run writes into a new version folder, so Lightning's "dirpath has changed"
        # warning would show on every resume; the same fact is logged instead.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="The dirpath has changed from")
            super().load_state_dict(state_dict)  # type: ignore[misc]
        if state_dict.get("dirpath") != getattr(self, "dirpath", None):
            logger.info(
                "resumed from another checkpoint folder (%s): only best_model_path is restored",
                state_dict.get("dirpath"),
            )

    def _remove_checkpoint(self, trainer, filepath: str) -> None:
        dirpath = getattr(self, "dirpath", None)
        path = str(filepath)
        if "://" not in path and not os.path.lexists(path):
            return  # already gone (Lightning skips it too)
        if (
            dirpath is None
            or "://" in path
            or not path.endswith(".ckpt")
            or not path_inside(path, dirpath)
            or not (os.path.isfile(path) and not os.path.islink(path))
        ):
            logger.warning("not removing %s: not a checkpoint file inside %s", path, dirpath)
            return
        super()._remove_checkpoint(trainer, filepath)  # type: ignore[misc]


class ModelCheckpoint(ConfinedCheckpointMixin, LightningModelCheckpoint):
    """Lightning's ``ModelCheckpoint``, confined (same name, so resumed runs find their state)."""
