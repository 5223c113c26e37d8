"""Widening a trained network's GRU state without changing what it computes.

A network with a wider ``hidden_dim`` starts from a narrower one's weights: the new state channels
start at zero and stay at zero until training moves them, so the widened network's flow and
uncertainty are the narrow network's (to rounding) at the first step.

Why the new channels stay at zero: the context encoder's new hidden rows are zero (``tanh(0) = 0``),
and the GRU's candidate rows for them are zero (``q = 0``), so ``h' = (1 - z) h + z q = 0`` whatever
the gates. Everything that reads the new channels (the gates, the candidate and the three heads) gets
fresh random columns, which multiply zeros at first; they are what carries the gradient back into the
zero rows, so the new channels learn (a zero on both sides would never leave zero).
"""

from __future__ import annotations

import torch

__all__ = ["GRU_STATE_KEY", "hidden_width", "widen_hidden_state"]

_GATES = ("update_block.gru.update_gate", "update_block.gru.reset_gate")
_CANDIDATE = "update_block.gru.candidate"
_HEADS = ("update_block.flow_head.conv1", "update_block.uncertainty_head.conv1", "update_block.mask_head.conv1")
_CONTEXT_HEAD = "context_encoder.head"
GRU_STATE_KEY = f"{_CANDIDATE}.bias"
"""The parameter whose length is the GRU state width."""


def hidden_width(state: dict[str, torch.Tensor]) -> int:
    """The GRU state width of a network ``state_dict``."""
    return int(state[GRU_STATE_KEY].shape[0])


def _columns(old: torch.Tensor, fresh: torch.Tensor, old_hidden: int, new_hidden: int) -> torch.Tensor:
    """(O, old_hidden + I, k, k) -> (O, new_hidden + I, k, k): the old hidden columns, then ``fresh``'s
    columns for the new hidden channels, then the old input columns."""
    new_columns = fresh[: old.shape[0], old_hidden:new_hidden].to(old)
    return torch.cat((old[:, :old_hidden], new_columns, old[:, old_hidden:]), dim=1)


def widen_hidden_state(state: dict[str, torch.Tensor], fresh: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A narrower network's ``state`` laid out for a network whose fresh ``state_dict`` is ``fresh``.

    The two networks differ only in ``hidden_dim`` (``fresh``'s is larger). Parameters without a hidden
    dimension are ``state``'s; the new parts are zero where they write the new channels and ``fresh``'s
    random values where they read them.

    Raises:
        ValueError: ``fresh`` is not wider, or the two differ in anything but the hidden width.
    """
    old_h, new_h = hidden_width(state), hidden_width(fresh)
    if new_h <= old_h:
        raise ValueError(f"the network's hidden width {new_h} is not wider than the weights' {old_h}")
    if set(state) != set(fresh):
        raise ValueError("the weights and the network have different parameters")
    touched = {f"{name}.{suffix}" for name in (_CONTEXT_HEAD, *_GATES, _CANDIDATE) for suffix in ("weight", "bias")}
    touched |= {f"{name}.weight" for name in _HEADS}
    for key in sorted(set(state) - touched):
        if state[key].shape != fresh[key].shape:
            raise ValueError(_differ(key, state, fresh))
    for name in (*_GATES, _CANDIDATE):  # the GRU's input (motion + context) must be the same width
        key = f"{name}.weight"
        if state[key].shape[1] - old_h != fresh[key].shape[1] - new_h:
            raise ValueError(_differ(key, state, fresh))
    out = dict(state)
    # context encoder head: [hidden | context] rows -> [hidden | new hidden (zero) | context]
    for suffix in ("weight", "bias"):
        old = state[f"{_CONTEXT_HEAD}.{suffix}"]
        zeros = old.new_zeros((new_h - old_h, *old.shape[1:]))
        out[f"{_CONTEXT_HEAD}.{suffix}"] = torch.cat((old[:old_h], zeros, old[old_h:]))
    # GRU: old rows keep their columns and read the new channels with fresh columns; new rows are
    # fresh for the gates and zero for the candidate (the new state stays at zero)
    for name in (*_GATES, _CANDIDATE):
        weight, bias = state[f"{name}.weight"], state[f"{name}.bias"]
        new_rows, new_bias = fresh[f"{name}.weight"][old_h:], fresh[f"{name}.bias"][old_h:]
        if name == _CANDIDATE:
            new_rows, new_bias = torch.zeros_like(new_rows), torch.zeros_like(new_bias)
        old_rows = _columns(weight, fresh[f"{name}.weight"], old_h, new_h)
        out[f"{name}.weight"] = torch.cat((old_rows, new_rows.to(weight)))
        out[f"{name}.bias"] = torch.cat((bias, new_bias.to(bias)))
    for name in _HEADS:  # the heads read the state alone: their columns are all hidden ones
        out[f"{name}.weight"] = _columns(state[f"{name}.weight"], fresh[f"{name}.weight"], old_h, new_h)
    for key, value in out.items():
        if value.shape != fresh[key].shape:
            raise ValueError(_differ(key, state, fresh))
    return out


def _differ(key: str, state: dict[str, torch.Tensor], fresh: dict[str, torch.Tensor]) -> str:
    return (
        f"the weights differ from the network in more than the hidden width ({key}: "
        f"{tuple(state[key].shape)} against {tuple(fresh[key].shape)})"
    )
