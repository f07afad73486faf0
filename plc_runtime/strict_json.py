"""The one JSON policy for everything the rig writes out: MQTT documents, HMI responses and
events, files, and every ``--json`` of the command line.

Strict JSON, always: a non-finite number (``NaN``, ``±Infinity``: a measurement cut short, a
KPI of an empty window) is written as ``null``, never as the non-standard ``NaN`` that browsers'
``JSON.parse`` and most JSON libraries refuse; paths are written as strings, numpy arrays and
scalars as their values. Anything else that JSON cannot hold raises :class:`TypeError` (or the
caller's ``default`` decides). Compact unless ``indent`` is given.

This module imports nothing heavy, so the command-line tools can use it without slowing their
start.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any


def finite_or_none(x: float) -> float | None:
    """One number as the policy writes it: a float, or None when it is not finite."""
    return float(x) if math.isfinite(x) else None


def json_safe(obj: Any) -> Any:
    """``obj`` as plain JSON values: every non-finite float (nested in dicts, lists, tuples)
    replaced by None, numpy arrays and scalars by their Python values, dict keys as strings."""
    if hasattr(obj, "tolist") and not isinstance(obj, str | bytes):  # numpy arrays, scalars
        obj = obj.tolist()
    if isinstance(obj, float):
        return finite_or_none(obj)
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def dumps(
    obj: Any,
    indent: int | None = None,
    *,
    sort_keys: bool = False,
    default: Callable[[Any], Any] | None = None,
) -> str:
    """Strict JSON (never ``NaN``/``Infinity``: ``null``); compact unless ``indent`` is given.
    ``default``: called for a value none of the rules above converts (its result is made safe
    too). Raises ``TypeError`` for what cannot be written, ``RecursionError`` for nesting deeper
    than the interpreter's recursion limit."""

    def convert(o: Any) -> Any:
        if isinstance(o, Path):
            return str(o)
        if hasattr(o, "tolist"):  # numpy arrays and scalars
            return json_safe(o.tolist())
        if default is not None:
            return json_safe(default(o))
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    separators = (",", ":") if indent is None else None
    return json.dumps(
        json_safe(obj),
        default=convert,
        allow_nan=False,
        separators=separators,
        indent=indent,
        sort_keys=sort_keys,
    )


__all__ = ["dumps", "json_safe"]
