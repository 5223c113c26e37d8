"""Writing results so that they appear complete or not at all, and never replace each other unasked.

Files and folders are written under a hidden temporary name beside their target and renamed
into place (a rename within one folder is atomic): a full disk, Ctrl-C or ``kill`` leaves the
target as it was. A folder is published with ``rename(2)``, which fails on a non-empty target, so
of two runs racing for the same new folder one fails with a message instead of silently
replacing the other. Published files get the permissions of the user's umask, not the 0600 /
0700 of temporary files.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

__all__ = [
    "FolderTaken",
    "Terminated",
    "apply_umask",
    "atomic_write",
    "check_no_overlap",
    "publish_folder",
    "sigterm_as_interrupt",
]


class FolderTaken(OSError):
    """The target folder was filled by someone else between the check and the publication."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that ``finally`` blocks clean up (exit code 143)."""

    exit_code = 143


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def apply_umask(path: str | os.PathLike, folder_mode: int = 0o777, file_mode: int = 0o666) -> None:
    """Give ``path`` (and, for a folder, everything in it) the modes a plain ``open``/``mkdir`` would."""
    mask = _umask()
    path = Path(path)
    items = [path, *path.rglob("*")] if path.is_dir() and not path.is_symlink() else [path]
    for item in items:
        if item.is_symlink():
            continue
        os.chmod(item, (folder_mode if item.is_dir() else file_mode) & ~mask)


@contextlib.contextmanager
def atomic_write(target: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``target``; on success flush, sync and rename it onto ``target``.

    On any error (``ENOSPC``, an interrupt) the temporary file is removed and ``target`` is untouched.

    Raises:
        IsADirectoryError: ``target`` is a folder.
    """
    target = Path(target)
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(target))
    try:
        fd, temporary = tempfile.mkstemp(prefix=f".{target.name}.partial-", dir=target.parent)
    except OSError as err:  # name the target, not the temporary file that could not be made
        raise OSError(err.errno, err.strerror, str(target)) from None
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        apply_umask(temporary)
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def publish_folder(staging: str | os.PathLike, target: str | os.PathLike, overwrite: bool) -> None:
    """Rename the finished ``staging`` folder to ``target``.

    ``target`` may be missing or an empty folder; with ``overwrite`` an existing one is moved
    aside first and removed after the rename.

    Raises:
        FolderTaken: ``target`` is not empty (another run published there) and ``overwrite`` is off.
    """
    staging, target = Path(staging), Path(target)
    apply_umask(staging)
    old = None
    if overwrite and target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
        os.rename(target, old / target.name)
    try:
        os.rename(staging, target)
    except OSError as err:
        if old is not None:  # put the old result back (it is kept, hidden, should that fail too)
            with contextlib.suppress(OSError):
                os.rename(old / target.name, target)
                old.rmdir()
        if err.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR):
            raise FolderTaken(
                err.errno, "was written by another run meanwhile; left as it is", str(target)
            ) from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def check_no_overlap(
    out: str | os.PathLike, option: str, others: dict[str, str | os.PathLike | None]
) -> None:
    """Refuse an output that is, lies inside, or contains one of ``others`` (symbolic links resolved).

    Args:
        out: the output to be written (or replaced).
        option: its option name for the message (``"--out"``).
        others: ``{option: path}`` of the inputs (``None`` entries are skipped).

    Raises:
        ValueError: ``"{option} {out}: ..."`` naming the input it overlaps.
    """
    mine = Path(os.path.realpath(out))
    for name, other in others.items():
        if other is None or str(other) == "":
            continue
        theirs = Path(os.path.realpath(other))
        if mine == theirs:
            relation = "is"
        elif theirs in mine.parents:
            relation = "lies inside"
        elif mine in theirs.parents:
            relation = "contains"
        else:
            continue
        raise ValueError(f"{option} {out}: {relation} {name} {other}; writing it could destroy the input")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` (cleanup runs) instead of ending the process at once."""

    def handler(signum: int, frame) -> None:
        raise Terminated()

    try:
        previous: Callable | int | None = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: signals cannot be handled here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
