"""The parser of a ``dxq`` tool: jsonargparse as ``dxq fit``, ``--config``, ``--print_config``, old spellings kept.

Options are spelled as in the Lightning commands (``--ckpt_path``, ``--image_size``); the
hyphenated spellings of earlier releases (``--image-size``, ``--ckpt``) still work as deprecated
aliases, listed at the end of ``--help``. Bad input is one line ``dxq CMD: error: ...``, exit code 2.
"""

from __future__ import annotations

import sys
from argparse import ArgumentError
from collections.abc import Sequence
from typing import Any

from jsonargparse import ActionConfigFile, ArgumentParser, Namespace

from dxq_lightning.cli.errors import check_config_files, one_line_error
from dxq_lightning.data.errors import DataError

__all__ = ["ToolParser", "on_off"]

DEPRECATED = "deprecated spellings, still accepted for one release"


class OnOff:
    """``on`` / ``off`` (also ``true`` / ``false``, as a YAML config writes them) as a bool."""

    def __call__(self, value: Any) -> bool:
        if isinstance(value, bool):
            return value
        text = str(value).lower()
        if text not in ("on", "off", "true", "false"):
            raise ValueError(f"expected on or off, got {value!r}")
        return text in ("on", "true")

    def __repr__(self) -> str:
        return "on|off"


on_off = OnOff()


class ToolParser(ArgumentParser):
    """A ``dxq`` tool's parser: ``--config``, ``--print_config``, options with their deprecated spellings."""

    def __init__(self, prog: str, description: str, example: str | None = None) -> None:
        super().__init__(prog=prog, description=description, exit_on_error=False)
        self.example = example
        self.renamed: list[tuple[str, str]] = []
        self.add_argument(
            "--config", action=ActionConfigFile, help="read options from a YAML file (--print_config writes one)"
        )

    def option(self, name: str, *old: str, group: Any = None, hyphen: bool = True, **kwargs: Any) -> None:
        """Add ``--name``; ``old`` and (``hyphen``, a name with ``_``) its hyphenated form are deprecated."""
        aliases = [f"--{a}" for a in old]
        if hyphen and "_" in name:
            aliases.append(f"--{name.replace('_', '-')}")
        (group or self).add_argument(f"--{name}", *aliases, **kwargs)
        self.renamed += [(alias, f"--{name}") for alias in aliases]

    def format_help(self) -> str:
        self.epilog = f"example: {self.example}" if self.example else None
        if self.renamed and not any(g.title == DEPRECATED for g in self._action_groups):
            renamed = ", ".join(f"{old} (now {new})" for old, new in self.renamed)
            self.add_argument_group(DEPRECATED, renamed)
        return super().format_help()

    def parse_or_exit_code(self, argv: Sequence[str]) -> Namespace | int:
        """The parsed options, or the exit code: 0 after ``--help`` or ``--print_config``, 2 after an error line."""
        argv = list(argv)
        try:
            check_config_files(argv)
            return self.parse_args(argv)
        except SystemExit as exit_:  # --help or --print_config, already printed
            return int(exit_.code or 0)
        except ArgumentError as err:
            message = one_line_error(str(err))
            sys.stderr.write(f"{self.prog}: error: {message} ({self.prog} --help lists the options)\n")
        except DataError as err:
            sys.stderr.write(f"{self.prog}: error: {err}\n")
        return 2

    def usage_error(self, message: str) -> int:
        """Write ``message`` as the tool's one error line; the exit code 2."""
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        return 2
