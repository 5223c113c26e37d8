"""The project's own warnings on the command line: one line ``dxq CMD: warning: ...``.

Python prints a warning as two lines, the file and line of the code that raised it and that
line of source; for a reader's "dropped 12 points with non-finite values" a user needs neither.
Warnings raised by this package are printed as one line; everyone else's as Python prints them.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path

__all__ = ["one_line_warnings"]


@contextlib.contextmanager
def one_line_warnings(prog: str) -> Iterator[None]:
    """While inside, this package's warnings print as ``{prog}: warning: {message}``."""
    original = warnings.showwarning
    package_dir = str(Path(__file__).parents[1])  # dxq_lightning/, not only cli/

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if str(filename).startswith(package_dir):
            (file or sys.stderr).write(f"{prog}: warning: {message}\n")
        else:
            original(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = original
