"""Block parameters: frozen pydantic models, broadcast over a batch axis.

Every block is built from one parameter model (scalar fields, validated by pydantic, the single
source of truth for names, units and ranges: the MQTT schema, the config file and the docs all use
these models). A batch of N instances may give each parameter as a scalar or as an array of shape
``(N,)``; :func:`batch_params` validates every element with the model and returns float arrays.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError

Array = NDArray[np.float64]


class BlockParams(BaseModel):
    """Base of all block parameter models: frozen, no unknown fields."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class BlockParamError(ValueError):
    """An unknown block name or invalid parameters; the message lists what is accepted."""


def describe_fields(model: type[BlockParams]) -> str:
    """One line per field: name, default and description, for error messages and docs."""
    lines = []
    for name, field in model.model_fields.items():
        default = "required" if field.is_required() else f"default {field.default!r}"
        desc = field.description or ""
        lines.append(f"  {name} ({default}) {desc}".rstrip())
    return "\n".join(lines)


def batch_params(
    model: type[BlockParams], batch: int, values: Mapping[str, Any]
) -> tuple[BlockParams, dict[str, Array]]:
    """Validate ``values`` for every batch element and broadcast them to arrays of shape (batch,).

    Returns the parameter model of element 0 (for reporting) and a dict of float arrays, one per
    numeric field. Non-numeric fields (e.g. a waveform name) must be the same for the whole batch.
    Raises :class:`BlockParamError` naming the field and the accepted parameters.
    """
    if batch < 1:
        raise BlockParamError(f"batch must be >= 1, got {batch}")
    unknown = sorted(set(values) - set(model.model_fields))
    if unknown:
        raise BlockParamError(
            f"{model.__name__}: unknown parameter(s) {unknown}; accepted:\n{describe_fields(model)}"
        )
    arrays: dict[str, Any] = {}
    for name, value in values.items():
        if isinstance(value, str | bool | tuple) or value is None:
            # strings, flags and tuples (vector-valued parameters) are the same for the batch
            arrays[name] = value
            continue
        arr = np.asarray(value)
        if arr.ndim == 0:
            arrays[name] = arr.item()
            continue
        if arr.shape != (batch,):
            raise BlockParamError(
                f"{model.__name__}: parameter {name!r} must be a scalar or have shape ({batch},),"
                f" got shape {arr.shape}"
            )
        arrays[name] = arr
    vector_names = [n for n, v in arrays.items() if isinstance(v, np.ndarray)]
    first: BlockParams | None = None
    seen: set[tuple[Any, ...]] = set()
    for i in range(batch if vector_names else 1):
        element = {n: (v[i].item() if n in vector_names else v) for n, v in arrays.items()}
        key = tuple(sorted(element.items()))
        if key in seen:
            continue
        seen.add(key)
        try:
            p = model(**element)
        except ValidationError as exc:
            where = f" (batch element {i})" if vector_names else ""
            raise BlockParamError(
                f"{model.__name__}{where}: {_explain(exc)}; accepted:\n{describe_fields(model)}"
            ) from None
        if first is None:
            first = p
    assert first is not None
    for name in vector_names:
        if isinstance(getattr(first, name), bool | str) and len(set(arrays[name].tolist())) > 1:
            raise BlockParamError(
                f"{model.__name__}: {name!r} must be the same for the whole batch"
            )
    out: dict[str, Array] = {}
    for name, field_value in first.model_dump().items():
        if isinstance(field_value, bool | str) or field_value is None:
            continue
        if isinstance(field_value, int | float):
            raw = arrays.get(name, field_value)
            out[name] = np.broadcast_to(np.asarray(raw, dtype=np.float64), (batch,)).copy()
    return first, out


def _explain(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "(model)"
        parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)


def as_batch(x: Any, batch: int, name: str = "input") -> Array:
    """Coerce a block input to a float array of shape (batch,), rejecting other shapes."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(batch, float(arr))
    if arr.shape != (batch,):
        raise ValueError(f"{name} must have shape ({batch},), got {arr.shape}")
    return arr
