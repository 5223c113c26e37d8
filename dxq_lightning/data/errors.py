"""The error every data problem raises: it names the file and says what is wrong."""

from __future__ import annotations

from pathlib import Path


class DataError(ValueError):
    """A dataset file or folder is missing, malformed or inconsistent.

    The message always starts with the offending path, so a user can go and look.
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
