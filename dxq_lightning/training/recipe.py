"""The training recipe as one command that runs it in order and resumes where it stopped.

``python -m dxq_lightning.training.recipe [--from N] [--dry-run]`` reads the ordered stage list
(``configs/recipe/recipe.yaml``, see docs/recipe.md). Stage ``N`` is one ``dxq fit`` of the base
config with the stage's configs stacked on it, from stage ``N - 1``'s weights, writing into
``<run_root>/stage<N>_<name>``, then ``dxq export-checkpoint`` of its ``last.ckpt`` to its weights file.
The run folder and both loggers are derived here, in one place, from the stage's number and name.

Resuming: the recipe goes on after the last stage whose weights file exists (or from ``--from N``);
a stage whose weights exist is skipped; a stage with a ``last.ckpt`` in its run folder continues
from it (``--ckpt_path``: the optimizer, the schedule and the random generators as they were); any
other stage starts from the previous stage's weights.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dxq_lightning.data.errors import DataError
from dxq_lightning.safe_yaml import load_yaml_file
from dxq_lightning.training.weight_dtypes import RELEASE_WEIGHT_DTYPES

__all__ = ["DEFAULT_RECIPE", "Recipe", "Stage", "load_recipe", "main", "stage_commands"]

DEFAULT_RECIPE = Path("configs/recipe/recipe.yaml")


@dataclass(frozen=True)
class Stage:
    """One ``dxq fit`` of the recipe.

    Attributes:
        number: the stage's place in the chain, from 1 (0 for an extra, run only by name).
        name: a short name; the run folder is ``stage<number>_<name>`` (an extra's is ``<name>``).
        configs: the configs stacked on the recipe's base, in order.
        run_dir: where the run writes its logs and checkpoints.
        weights: the exported weights (what the next stage starts from).
        export_set: ``NAME=VALUE`` settings of the export (``dxq export-checkpoint --set``).
        init_from: the weights the stage starts from (None: from scratch).
        weights_dtype: how the export stores the weights (``float16``: half the file, for a network that
            would not fit ``checkpoints/``' 10 MB in float32).
    """

    number: int
    name: str
    configs: tuple[str, ...]
    run_dir: Path
    weights: Path
    export_set: tuple[str, ...] = ()
    init_from: Path | None = None
    weights_dtype: str = "float32"


@dataclass(frozen=True)
class Recipe:
    """The base config, the chain of stages and the extras (``configs/recipe/recipe.yaml``)."""

    base: str
    stages: tuple[Stage, ...]
    extras: tuple[Stage, ...] = field(default_factory=tuple)


def _stage(entry: Any, number: int, run_root: Path, previous: Stage | None, where: str) -> Stage:
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str) or not entry.get("configs"):
        raise ValueError(f"{where}: every stage needs a name and a list of configs, got {entry!r}")
    unknown = sorted(set(entry) - {"name", "configs", "weights", "export_set", "init_from", "weights_dtype"})
    if unknown:
        raise ValueError(f"{where}: stage {entry['name']!r} has unknown keys {unknown}")
    weights_dtype = entry.get("weights_dtype", "float32")
    if weights_dtype not in RELEASE_WEIGHT_DTYPES:
        raise ValueError(f"{where}: stage {entry['name']!r}: weights_dtype {weights_dtype!r} is not "
                         f"{' or '.join(RELEASE_WEIGHT_DTYPES)}")
    folder = f"stage{number}_{entry['name']}" if number else entry["name"]
    run_dir = run_root / folder
    init_from = entry.get("init_from")
    return Stage(
        number=number,
        name=entry["name"],
        configs=tuple(str(c) for c in entry["configs"]),
        run_dir=run_dir,
        weights=Path(entry.get("weights") or run_dir / "weights.ckpt"),
        export_set=tuple(str(s) for s in entry.get("export_set") or ()),
        init_from=Path(init_from) if init_from else (previous.weights if previous else None),
        weights_dtype=weights_dtype,
    )


def load_recipe(path: str | Path = DEFAULT_RECIPE) -> Recipe:
    """The recipe file as stages numbered from 1 in their order.

    Raises:
        ValueError: the file is missing or malformed (naming it and the stage).
    """
    try:
        raw = load_yaml_file(Path(path), "the recipe")
    except DataError as err:
        raise ValueError(str(err)) from None
    if not isinstance(raw, dict) or not isinstance(raw.get("base"), str) or not raw.get("stages"):
        raise ValueError(f"{path}: expected 'base' (a config) and 'stages' (a list)")
    run_root = Path(raw.get("run_root") or "runs/recipe")
    stages: list[Stage] = []
    for number, entry in enumerate(raw["stages"], start=1):
        stages.append(_stage(entry, number, run_root, stages[-1] if stages else None, str(path)))
    extras = tuple(_stage(entry, 0, run_root, None, str(path)) for entry in raw.get("extras") or ())
    return Recipe(base=raw["base"], stages=tuple(stages), extras=extras)


def _loggers(run_dir: Path) -> str:
    """TensorBoard and CSV logs in the stage's folder (``csv/`` for the CSV curves)."""
    loggers = [
        {"class_path": "lightning.pytorch.loggers.TensorBoardLogger", "init_args": {"save_dir": str(run_dir)}},
        {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": str(run_dir), "name": "csv"}},
    ]
    return json.dumps(loggers)


def last_checkpoint(run_dir: Path) -> Path | None:
    """The newest ``last.ckpt`` under a stage's folder (a resumed run writes a new version folder)."""
    found = [p for p in run_dir.rglob("last.ckpt") if p.is_file()] if run_dir.is_dir() else []
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def stage_commands(recipe: Recipe, stage: Stage, extra_args: Sequence[str] = ()) -> list[list[str]]:
    """The ``dxq fit`` (continuing a ``last.ckpt`` if there is one) and ``dxq export-checkpoint`` of a stage."""
    fit = ["dxq", "fit", "--config", recipe.base]
    for config in stage.configs:
        fit += ["--config", config]
    fit += ["--trainer.default_root_dir", str(stage.run_dir), "--trainer.logger", _loggers(stage.run_dir)]
    resume = last_checkpoint(stage.run_dir)
    if resume is not None:
        fit += ["--ckpt_path", str(resume)]
    elif stage.init_from is not None:
        fit += ["--model.init_from", str(stage.init_from)]
    fit += list(extra_args)
    export = ["dxq", "export-checkpoint", str(resume or stage.run_dir / "<its last.ckpt>"), str(stage.weights)]
    for setting in stage.export_set:
        export += ["--set", setting]
    if stage.weights_dtype != "float32":
        export += ["--weights-dtype", stage.weights_dtype]
    return [fit, export]


def _run(command: list[str]) -> int:
    """Run ``dxq ...`` in a child process of this interpreter (its exit code)."""
    return subprocess.run([sys.executable, "-m", "dxq_lightning.cli", *command[1:]], check=False).returncode


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module docstring); exit code 0, 2 for a bad recipe, or a stage's own."""
    parser = argparse.ArgumentParser(
        prog="python -m dxq_lightning.training.recipe",
        description="Run the training recipe in order, skipping stages whose weights exist and continuing "
        "a stage from its last.ckpt. Arguments after -- go to every dxq fit.",
    )
    parser.add_argument("--recipe", type=Path, default=DEFAULT_RECIPE, help="the ordered stage list")
    parser.add_argument(
        "--from", dest="first", type=int, metavar="N",
        help="start at stage N (default: after the last stage whose weights exist)",
    )  # fmt: skip
    parser.add_argument("--stage", metavar="NAME", help="run only this stage or extra (by name)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args, extra = parser.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    out = sys.stdout
    try:
        recipe = load_recipe(args.recipe)
    except ValueError as err:
        sys.stderr.write(f"recipe: error: {err}\n")
        return 2
    if args.stage:
        stages = [s for s in (*recipe.stages, *recipe.extras) if s.name == args.stage]
        if not stages:
            known = [s.name for s in (*recipe.stages, *recipe.extras)]
            sys.stderr.write(f"recipe: error: no stage named {args.stage!r}; known: {known}\n")
            return 2
    else:
        done = [s.number for s in recipe.stages if s.weights.is_file()]
        first = args.first if args.first is not None else max(done, default=0) + 1
        stages = [s for s in recipe.stages if s.number >= first]
        for stage in recipe.stages[: first - 1]:
            state = f"done, {stage.weights} exists" if stage.weights.is_file() else f"skipped (from stage {first})"
            out.write(f"# stage {stage.number} ({stage.name}): {state}\n")
    for stage in stages:
        label = f"stage {stage.number} ({stage.name})" if stage.number else stage.name
        if stage.weights.is_file():
            out.write(f"# {label}: done, {stage.weights} exists\n")
            continue
        if not args.dry_run and stage.init_from is not None and not stage.init_from.is_file():
            if last_checkpoint(stage.run_dir) is None:
                sys.stderr.write(f"recipe: error: {label} starts from {stage.init_from}, which does not exist\n")
                return 2
        out.write(f"# {label}\n")
        for step in (0, 1):  # the fit, then the export of the last.ckpt it wrote
            command = stage_commands(recipe, stage, extra)[step]
            out.write(f"{shlex.join(command)}\n")
            out.flush()
            code = 0 if args.dry_run else _run(command)
            if code != 0:
                return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
