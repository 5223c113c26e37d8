"""Bad command-line input as one line: jsonargparse's messages condensed, broken ``--config`` files named."""

from __future__ import annotations

import re
from pathlib import Path

from dxq_lightning.data.errors import DataError

__all__ = ["check_config_files", "config_files", "one_line_error"]

PARSER_KEY = re.compile(r'Parser key "([^"]+)":(.*)')
UNION_NOISE = ("Does not validate", "Subtypes:", "Errors:", "- ", "Given value")


def one_line_error(message: str) -> str:
    """jsonargparse's multi-line error as one line: ``full.key: what is wrong``.

    A nested error (a value inside a union such as ``data.train``) reads
    ``Parser key "data.train": ... Parser key "kind": Expected ...``; the keys are joined.
    """
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    keys: list[str] = []
    for line in lines:
        match = PARSER_KEY.fullmatch(line)
        if match:
            key = match.group(1)
            keys.append(key if not keys or key.startswith(keys[-1] + ".") else f"{keys[-1]}.{key}")
            if match.group(2).strip():
                return f"{keys[-1]}: {match.group(2).strip()}"
        elif keys and not line.startswith(UNION_NOISE):
            return f"{keys[-1]}: {line}"
    return " ".join(lines)


def config_files(argv: list[str]) -> list[str]:
    """The files of every ``--config`` / ``-c`` in ``argv``, in order."""
    files = []
    for i, arg in enumerate(argv):
        if arg in ("--config", "-c") and i + 1 < len(argv):
            files.append(argv[i + 1])
        elif arg.startswith("--config="):
            files.append(arg.split("=", 1)[1])
    return files


def check_config_files(argv: list[str]) -> None:
    """Raise ``DataError`` naming the first ``--config`` file that is not readable YAML.

    jsonargparse's own message does not say which of several stacked configs is broken.
    """
    from dxq_lightning.safe_yaml import load_yaml_file

    for name in config_files(argv):
        path = Path(name)
        if not path.is_file():
            continue  # jsonargparse names a missing file itself
        try:
            load_yaml_file(path, "a --config file")  # bounded: no alias bomb, no deep nesting
        except DataError as err:
            raise DataError(path, f"--config: {err.problem}") from None
