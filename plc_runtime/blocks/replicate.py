"""Branching a batch of block states: ``take(block, idx)`` returns a copy whose batch element j is
element ``idx[j]`` of the original, state and parameters alike.

This is how a settled loop is branched into many candidates (settle once, then evaluate every
compensator candidate from the same state) without a second implementation of any block: every
block keeps its per-element state and parameters in numpy arrays whose first axis is the batch.
"""

from __future__ import annotations

import copy
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

T = TypeVar("T")


def _take_value(value: Any, batch: int, idx: NDArray[np.intp]) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim >= 1 and value.shape[0] == batch:
            return value[idx].copy()
        return value.copy()
    if isinstance(value, dict):
        return {k: _take_value(v, batch, idx) for k, v in value.items()}
    if hasattr(value, "__dict__") and not isinstance(value, BaseModel) and _has_arrays(value):
        return _take_object(value, batch, idx)
    return value


def _has_arrays(obj: Any) -> bool:
    return any(isinstance(v, np.ndarray) for v in vars(obj).values())


def _take_object(obj: T, batch: int, idx: NDArray[np.intp]) -> T:
    new = copy.copy(obj)
    for name, value in vars(obj).items():
        setattr(new, name, _take_value(value, batch, idx))
    return new


def take(block: T, idx: NDArray[np.intp] | list[int]) -> T:
    """A copy of ``block`` (anything with ``batch``) restricted or replicated to ``idx``."""
    index = np.asarray(idx, dtype=np.intp)
    batch = int(block.batch)  # type: ignore[attr-defined]
    if index.ndim != 1 or (index.size and (index.min() < 0 or index.max() >= batch)):
        raise IndexError(f"indices must be a 1-d array within 0..{batch - 1}")
    new = _take_object(block, batch, index)
    new.batch = int(index.size)  # type: ignore[attr-defined]
    return new
