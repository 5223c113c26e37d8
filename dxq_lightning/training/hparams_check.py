"""Hyper-parameters checked against :class:`~dxq_lightning.training.DXQNetModule`'s own signature.

A checkpoint's ``hyper_parameters`` (and ``dxq export-checkpoint --set``) become constructor
arguments: a name the module or one of its setting groups does not have, or a value its
annotation does not allow (an ``inference.pose_solver`` of ``"os.system"``, a NaN learning rate),
is refused here, naming where it came from, instead of failing later in a message about
something else. The hyper-parameters are read in the nested layout
(:func:`~dxq_lightning.model.config.nested_hparams`, which also reads earlier flat checkpoints).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import types
import typing
from collections.abc import Mapping
from functools import lru_cache
from typing import Any, Literal, Union

from dxq_lightning.model.checkpoint_content import COUNT_BOUNDS
from dxq_lightning.model.config import nested_hparams

__all__ = ["check_hyper_parameters", "module_parameters"]

LIGHTNING_ONLY = frozenset({"_instantiator"})
"""Names LightningCLI adds to a module's hyper-parameters (checked by the checkpoint reader)."""


@lru_cache(maxsize=1)
def module_parameters() -> dict[str, Any]:
    """``{name: annotation}`` of ``DXQNetModule.__init__``."""
    from dxq_lightning.training.module import DXQNetModule

    hints = typing.get_type_hints(DXQNetModule.__init__, localns=vars(inspect.getmodule(DXQNetModule)))
    names = [n for n in inspect.signature(DXQNetModule.__init__).parameters if n != "self"]
    return {n: hints.get(n, Any) for n in names}


def _allowed(value: Any, annotation: Any) -> bool:
    """Whether ``value`` (a plain YAML / checkpoint value) fits ``annotation``."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is Any:
        return True
    if annotation is type(None):
        return value is None
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in args)
    if origin in (Union, types.UnionType):
        return any(_allowed(value, a) for a in args)
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if annotation is str:
        return isinstance(value, str)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_allowed(v, a) for v, a in zip(value, args))
        return all(_allowed(v, args[0]) for v in value) if args else True
    if origin is dict or annotation is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    return False


def check_hyper_parameters(hparams: Mapping[str, Any], where: str) -> None:
    """Refuse a name ``DXQNetModule`` does not take or a value its annotation does not allow.

    Args:
        hparams: names and values (a checkpoint's ``hyper_parameters``, ``--set`` updates), nested
            or in the flat layout of earlier checkpoints.
        where: what to name in the message (``"model.ckpt"``, ``"--set"``).

    Raises:
        ValueError: ``"{where}: ..."`` naming the first offending hyper-parameter.
    """
    known = module_parameters()
    for name, value in nested_hparams(hparams).items():
        if name in LIGHTNING_ONLY:
            continue
        if name not in known:
            raise ValueError(
                f"{where}: no hyper-parameters named {[name]} in DXQ-Net (injected, or from another "
                f"version); known: {sorted(known)}"
            )
        if dataclasses.is_dataclass(known[name]):
            _check_group(name, value, known[name], where)
        else:
            _check_value(name, value, known[name], where)


def _check_group(name: str, value: Any, config: type, where: str) -> None:
    """One setting group (``network``, ``inference`` ...): a mapping of its fields' values."""
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: hyper-parameter {name} = {value!r} is not allowed; expected a mapping")
    fields = _group_fields(config)
    for field, field_value in value.items():
        if field not in fields:
            raise ValueError(
                f"{where}: no hyper-parameters named {[f'{name}.{field}']} in DXQ-Net (injected, or from "
                f"another version); known in {name}: {sorted(fields)}"
            )
        _check_value(f"{name}.{field}", field_value, fields[field], where)


@lru_cache(maxsize=None)
def _group_fields(config: type) -> dict[str, Any]:
    hints = typing.get_type_hints(config)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(config)}


def _check_value(name: str, value: Any, annotation: Any, where: str) -> None:
    if not _allowed(value, annotation):
        allowed = typing.get_args(annotation) if typing.get_origin(annotation) is Literal else None
        hint = f"one of {list(allowed)}" if allowed else f"a value of type {_type_name(annotation)}"
        raise ValueError(f"{where}: hyper-parameter {name} = {value!r} is not allowed; expected {hint}")
    low, high = COUNT_BOUNDS.get(name, (None, None))
    if low is not None and value is not None and not low <= value <= high:  # None: the default count
        raise ValueError(f"{where}: hyper-parameter {name} = {value!r} is out of range; expected {low} to {high}")


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")
