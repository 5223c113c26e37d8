"""YAML and JSON for files a user hands over, with bounded cost: no alias bomb, no deep nesting.

``yaml.safe_load`` runs no code, but a few hundred bytes of nested aliases ("billion laughs")
expand to billions of nodes once anything walks the result, and a few thousand nested brackets
exhaust Python's recursion in the constructor. Before constructing anything, the document's
events are scanned (libyaml's parser, no recursion) and refused when its nesting, its aliases or
the number of nodes it expands to exceed limits no calibration or config file comes near.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from dxq_lightning.data.errors import DataError

__all__ = [
    "MAX_ALIASES",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_TEXT_BYTES",
    "load_json_text",
    "load_yaml_file",
    "load_yaml_text",
]

MAX_DEPTH = 64
"""Nesting levels of mappings and lists (configs here use under 10)."""
MAX_ALIASES = 1000
"""``*alias`` references in one document."""
MAX_NODES = 1_000_000
"""Nodes of the document with every alias expanded."""
MAX_TEXT_BYTES = 16 * 2**20
"""Largest file read as YAML / JSON (a calib.yaml is under 1 kB, a config under 20 kB)."""

_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_problem(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    return f"{problem}{where}"


def check_yaml_cost(text: str) -> str | None:
    """What makes ``text`` too costly to load (depth, aliases, expanded size), or None.

    Raises:
        yaml.YAMLError: the text is not YAML.
    """
    anchors: dict[str, int] = {}
    stack: list[list[Any]] = [[None, 0]]  # [anchor, nodes inside] per open collection
    aliases = 0
    for event in yaml.parse(text, Loader=_Loader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            stack.append([event.anchor, 0])
            if len(stack) - 1 > MAX_DEPTH:
                return f"is nested deeper than {MAX_DEPTH} levels"
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, inside = stack.pop()
            size = inside + 1
            if anchor is not None:
                anchors[anchor] = size
            stack[-1][1] += size
        elif isinstance(event, yaml.ScalarEvent):
            if event.anchor is not None:
                anchors[event.anchor] = 1
            stack[-1][1] += 1
        elif isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                return f"has more than {MAX_ALIASES} aliases (*name)"
            stack[-1][1] += anchors.get(event.anchor, 1)
        else:
            continue
        if stack[-1][1] > MAX_NODES:
            return f"expands to more than {MAX_NODES:,} values (nested aliases)"
    return None


def load_yaml_text(text: str, where: str | Path) -> Any:
    """``yaml.safe_load(text)`` within the limits above.

    Raises:
        DataError: ``"{where}: ..."``: not YAML (with line and column), or too costly to load.
    """
    if len(text) > MAX_TEXT_BYTES:
        raise DataError(where, f"refused: {len(text):,} characters of YAML (at most {MAX_TEXT_BYTES:,})")
    try:
        problem = check_yaml_cost(text)
        if problem is not None:
            raise DataError(where, f"refused: the YAML {problem}")
        return yaml.load(text, Loader=_Loader)  # noqa: S506 -- a safe loader
    except yaml.YAMLError as err:
        raise DataError(where, f"not valid YAML: {_yaml_problem(err)}") from None


def load_json_text(text: str, where: str | Path) -> Any:
    """``json.loads(text)``, refusing deep nesting and oversized text with a ``DataError``."""
    if len(text) > MAX_TEXT_BYTES:
        raise DataError(where, f"refused: {len(text):,} characters of JSON (at most {MAX_TEXT_BYTES:,})")
    try:
        return json.loads(text)
    except RecursionError:
        raise DataError(where, "refused: the JSON is nested too deeply") from None
    except json.JSONDecodeError as err:
        raise DataError(where, f"not valid JSON: {err}") from None


def load_yaml_file(path: str | Path, what: str = "a YAML file") -> Any:
    """Read ``path`` (UTF-8, at most :data:`MAX_TEXT_BYTES`) and :func:`load_yaml_text` it.

    Raises:
        DataError: naming ``path``: missing, not a regular file, too large, not text, not YAML, too costly.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, f"{what} is expected here: {'a folder' if path.is_dir() else 'no such file'}")
    size = path.stat().st_size
    if size > MAX_TEXT_BYTES:
        raise DataError(path, f"refused: {size:,} bytes is too large for {what} (at most {MAX_TEXT_BYTES:,})")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise DataError(path, f"not a text file (not UTF-8); expected {what}") from None
    return load_yaml_text(text, path)
