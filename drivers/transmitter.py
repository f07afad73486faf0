"""Field-signal scalings shared by the runtime and the simulated rig.

* Level transmitter: the rig's calibration (thesis eq. 7.3) ``H[cm] = 7.3879 I[mA] - 114.6``.
* NAMUR NE43 signal checks: below 3.6 mA or above 21 mA is an instrument/wiring fault.
* E/P converter: valve command 0-100 % <-> 4-20 mA.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

T = TypeVar("T", float, NDArray[np.float64])

NE43_LOW_MA = 3.6
NE43_HIGH_MA = 21.0


class LevelCalibration(BaseModel):
    """Linear transmitter calibration ``H = slope * I + offset`` (cm, mA)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    slope_cm_per_ma: float = Field(7.3879, gt=0.0, description="cm per mA (thesis eq. 7.3)")
    offset_cm: float = Field(-114.6, description="level at 0 mA, cm (thesis eq. 7.3)")

    def level_cm(self, current_ma: T) -> T:
        return self.slope_cm_per_ma * current_ma + self.offset_cm

    def current_ma(self, level_cm: T) -> T:
        return (level_cm - self.offset_cm) / self.slope_cm_per_ma


def ne43_fault(current_ma: float) -> bool:
    """True for an NE43 failure signal (< 3.6 mA or > 21 mA)."""
    return bool(current_ma < NE43_LOW_MA or current_ma > NE43_HIGH_MA)


class EPConverter(BaseModel):
    """E/P converter: valve command % <-> loop current mA (linear, 4-20 mA by default)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    low_ma: float = Field(4.0, ge=0.0, le=24.0)
    high_ma: float = Field(20.0, ge=0.0, le=24.0)

    def current_ma(self, command_pct: T) -> T:
        return self.low_ma + (self.high_ma - self.low_ma) * command_pct / 100.0

    def command_pct(self, current_ma: T) -> T:
        return (current_ma - self.low_ma) * 100.0 / (self.high_ma - self.low_ma)
