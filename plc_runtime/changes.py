"""Run-time changes to the controller, validated before they reach the scan loop.

Each change is a frozen pydantic model (the MQTT commands are these bodies plus an ``id``).
:func:`prepare` validates a change completely, including building the new block from its
parameters, so an invalid change is rejected with a reason that names the field and nothing is
touched; the scan loop then only installs what was prepared, at a scan boundary.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .blocks import (
    BlockParamError,
    Compensator,
    StictionModel,
    make_compensator,
    make_stiction,
)
from .blocks.pi import PIParams


class _Change(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class CompensatorChange(_Change):
    kind: Literal["compensator"] = "compensator"
    name: str = Field(..., min_length=1, max_length=64)
    params: dict[str, Any] = Field(default_factory=dict)


class StictionChange(_Change):
    kind: Literal["stiction"] = "stiction"
    model: str = Field(..., min_length=1, max_length=64)
    params: dict[str, Any] = Field(default_factory=dict)


class SetpointChange(_Change):
    kind: Literal["setpoint"] = "setpoint"
    value_cm: float = Field(..., ge=0.0, le=30.0, allow_inf_nan=False)


class PIChange(_Change):
    kind: Literal["pi"] = "pi"
    kc: float | None = Field(None, gt=0.0, le=1000.0, allow_inf_nan=False)
    ti_s: float | None = Field(None, gt=0.0, le=1e5, allow_inf_nan=False)
    sp_weight: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)


class ModeChange(_Change):
    kind: Literal["mode"] = "mode"
    mode: Literal["auto", "manual"]
    output_pct: float | None = Field(None, ge=0.0, le=100.0, allow_inf_nan=False)


class SafeActionChange(_Change):
    kind: Literal["safe_action"] = "safe_action"
    action: Literal["hold", "safe_output", "manual"]
    output_pct: float | None = Field(None, ge=0.0, le=100.0, allow_inf_nan=False)


Change = Annotated[
    CompensatorChange | StictionChange | SetpointChange | PIChange | ModeChange | SafeActionChange,
    Field(discriminator="kind"),
]


@dataclass(frozen=True)
class Prepared:
    """A validated change, ready to install at a scan boundary."""

    change: BaseModel
    compensator: Compensator | None = None
    stiction: StictionModel | None = None
    pi_params: dict[str, float] | None = None


class ChangeRejectedError(ValueError):
    pass


def prepare(change: BaseModel, dt: float, pi_params: PIParams) -> Prepared:
    """Validate ``change`` completely; raises :class:`ChangeRejectedError` with the reason."""
    try:
        if isinstance(change, CompensatorChange):
            return Prepared(
                change, compensator=make_compensator(change.name, dt, 1, **change.params)
            )
        if isinstance(change, StictionChange):
            return Prepared(change, stiction=make_stiction(change.model, 1, **change.params))
        if isinstance(change, PIChange):
            given = {k: v for k, v in change.model_dump(exclude={"kind"}).items() if v is not None}
            if not given:
                raise ChangeRejectedError("pi: give at least one of kc, ti_s, sp_weight")
            merged = {**pi_params.model_dump(), **given}
            PIParams(**merged)
            return Prepared(change, pi_params=given)
        if isinstance(change, ModeChange) and change.mode == "manual" and change.output_pct is None:
            return Prepared(change)
        if (
            isinstance(change, SafeActionChange)
            and change.action == "safe_output"
            and change.output_pct is None
        ):
            raise ChangeRejectedError("safe_action: 'safe_output' needs output_pct")
        return Prepared(change)
    except ChangeRejectedError:
        raise
    except (BlockParamError, ValueError, TypeError) as exc:
        raise ChangeRejectedError(str(exc)) from None
