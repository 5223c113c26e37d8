"""Checked access to the files a user hands over: they exist, are regular files, and are not too large.

Every check raises a :class:`~dxq_lightning.data.errors.DataError` naming the path, before
anything is read or allocated (a FIFO would block a reader forever, a sparse file or a lying
header can claim terabytes).
"""

from __future__ import annotations

from pathlib import Path

from dxq_lightning.data.errors import DataError

__all__ = [
    "MAX_POINT_FILE_BYTES",
    "MAX_TEXT_FILE_BYTES",
    "check_file_size",
    "read_text",
    "path_kind",
    "require_dir",
    "require_file",
]

MAX_POINT_FILE_BYTES = 2**30
"""Largest point cloud file read (1 GiB: 67 million KITTI points; a 128-beam scan is about 20 MB)."""
MAX_TEXT_FILE_BYTES = 16 * 2**20
"""Largest calibration text read (KITTI's are under 2 kB)."""


def check_file_size(path: Path, what: str, limit: int = MAX_POINT_FILE_BYTES) -> int:
    """The size of ``path`` in bytes; a ``DataError`` when it is over ``limit`` (before anything is read).

    A sparse file or a lying header can claim terabytes; nothing is allocated for it.
    """
    size = path.stat().st_size
    if size > limit:
        raise DataError(path, f"refused: {size:,} bytes is more than {what} may have ({limit:,})")
    return size


def path_kind(path: Path) -> str:
    """What exists at ``path``, in a user's words: ``"a folder"``, ``"a file"``, ``"a named pipe (FIFO)"`` ..."""
    if path.is_dir():
        return "a folder"
    if path.is_file():
        return "a file"
    if path.is_fifo():
        return "a named pipe (FIFO)"
    if path.is_char_device() or path.is_block_device():
        return "a device"
    if path.is_socket():
        return "a socket"
    return "not a file or folder"


def _require(path: str | Path, wanted: str, what: str) -> Path:
    path = Path(path)
    if not (path.is_dir() if wanted == "a folder" else path.is_file()):
        noun = "folder" if wanted == "a folder" else "file"
        problem = f"is {path_kind(path)}, not {wanted}" if path.exists() else f"{noun} does not exist"
        raise DataError(path, f"{problem} (expected the {what})")
    return path


def require_dir(path: str | Path, what: str) -> Path:
    """Return ``path`` as a ``Path``; raise ``DataError`` unless it is an existing folder.

    ``what`` says what the folder should hold, for the message (e.g. ``"KITTI root"``).
    """
    return _require(path, "a folder", what)


def require_file(path: str | Path, what: str) -> Path:
    """Return ``path`` as a ``Path``; raise ``DataError`` unless it is an existing regular file."""
    return _require(path, "a regular file", what)


def read_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of ``path``; a ``DataError`` (not a ``UnicodeDecodeError``) for a binary file."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise DataError(path, f"is {path_kind(path)}, not a regular file; expected {what}")
    try:
        check_file_size(path, what, MAX_TEXT_FILE_BYTES)
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise DataError(path, f"not a text file (byte {err.start} is not UTF-8); expected {what}") from None
    except OSError as err:
        raise DataError(path, f"cannot be read ({err.strerror or err}); expected {what}") from None
