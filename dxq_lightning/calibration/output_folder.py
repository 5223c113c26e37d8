"""``dxq calibrate --out``: checked before any work, written in a hidden folder, published by rename."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.data.files import path_kind
from dxq_lightning.safe_files import FolderTaken, check_no_overlap, publish_folder

__all__ = ["OutputFolder"]


class OutputFolder:
    """``--out``, written all at once: files go to a hidden folder beside it, renamed at the end.

    Created before any work, so an unwritable place fails at once; an error or an interrupt
    leaves ``--out`` as it was (:meth:`discard` removes the hidden folder). An existing result is
    only replaced with ``overwrite``; without it, a run that finds ``--out`` filled by another one
    at the end fails instead of replacing it.

    Args:
        out: the ``--out`` folder.
        overwrite: replace a non-empty ``out``.
        inputs: ``{option: path}`` the run reads (``--data``, ``--ckpt`` ...): ``out`` may not be,
            lie inside or contain one of them (symbolic links resolved), with or without ``overwrite``.
    """

    def __init__(
        self, out: str | Path, overwrite: bool, inputs: dict[str, str | Path | None] | None = None
    ) -> None:
        self.out = Path(out)
        self.overwrite = overwrite
        if self.out.exists() and not self.out.is_dir():
            raise CalibrateError(f"--out {self.out}: exists and is {path_kind(self.out)}, not a folder")
        try:
            check_no_overlap(self.out, "--out", inputs or {})
        except ValueError as err:
            raise CalibrateError(str(err)) from None
        if self.out.is_dir() and any(self.out.iterdir()) and not overwrite:
            raise CalibrateError(f"--out {self.out}: folder is not empty; pass --overwrite to replace it")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-", dir=self.out.parent))
        except OSError as err:
            raise CalibrateError(f"--out {self.out}: cannot write there ({err.strerror or err})") from None

    def publish(self, paths: list[Path]) -> list[Path]:
        """Move the finished folder into place; ``paths`` as they are then.

        Raises:
            CalibrateError: ``--out`` was filled by another run meanwhile (without ``overwrite``).
        """
        try:
            publish_folder(self.staging, self.out, self.overwrite)
        except FolderTaken:
            raise CalibrateError(
                f"--out {self.out}: another run wrote results there while this one ran; left as it is "
                "(choose another --out, or pass --overwrite to replace it)"
            ) from None
        return [self.out / p.relative_to(self.staging) for p in paths]

    def discard(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)
