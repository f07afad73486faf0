"""Register map of the tank's analog I/O module (Modbus): defined once, for slave and runtime.

The default map describes a generic 4-20 mA I/O module at unit id 1 (PDU addresses, 0-based; the
Modicon numbers 3xxxx/4xxxx in brackets are what most tools and data sheets print):

input registers (function 4, read-only)
    0 (30001)  level transmitter loop current, raw (default: uint16 in uA)
    1 (30002)  module status, bit flags (:class:`ModuleStatus`)
    2 (30003)  E/P output readback: the current actually driven, raw (the safe value when the
               watchdog has tripped)
holding registers (functions 3, 6, 16)
    0 (40001)  E/P output current set-point, raw (default uA), accepted within 0-24 mA
    1 (40002)  communication-watchdog timeout, ms (0 = disabled)
    2 (40003)  watchdog safe output value, raw (default uA)
    3 (40004)  register-map version, read-only
"truth" input registers (simulator only, a real module has none; for tests and plots)
    100 (30101) true tank level, 0.01 cm
    101 (30102) true valve stem position, 0.01 %
    102 (30103) plant step counter, modulo 65536

Raw <-> mA scaling is linear between two points with raw limits (:class:`RawScaling`); the default
is raw = uA (0-65535 <-> 0-65.535 mA), so NE43 fault currents such as 3000 uA or 22000 uA are
representable. A real module (0-65535 <-> 0-20 mA, 0-32760 <-> 4-20 mA, ...) is described by
configuration, not code: ``RegisterMap.model_validate(toml_table)``.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

UINT16_MAX = 0xFFFF
INT16_MIN = -0x8000
INT16_MAX = 0x7FFF

# ---- default addresses (PDU, 0-based) --------------------------------------------------------
LEVEL_CURRENT_IR = 0
STATUS_IR = 1
OUTPUT_READBACK_IR = 2
OUTPUT_CURRENT_HR = 0
WATCHDOG_TIMEOUT_HR = 1
WATCHDOG_SAFE_OUTPUT_HR = 2
MAP_VERSION_HR = 3
TRUTH_LEVEL_IR = 100
TRUTH_VALVE_IR = 101
TRUTH_STEP_IR = 102

DEFAULT_UNIT_ID = 1
REGISTER_MAP_VERSION = 1

TRUTH_LEVEL_CM_PER_COUNT = 0.01
TRUTH_VALVE_PCT_PER_COUNT = 0.01

# module input diagnostics (NAMUR NE43 limits, as in drivers.transmitter)
INPUT_UNDERRANGE_MA = 3.6
INPUT_OVERRANGE_MA = 21.0
INPUT_WIRE_BREAK_MA = 1.0


def modicon_input(address: int) -> int:
    """Modicon number of input register ``address`` (0 -> 30001)."""
    return 30001 + address


def modicon_holding(address: int) -> int:
    """Modicon number of holding register ``address`` (0 -> 40001)."""
    return 40001 + address


class ModuleStatus(enum.IntFlag):
    """Bits of the module status input register."""

    WATCHDOG_TRIPPED = 1 << 0  # the master wrote no output within the watchdog timeout
    OUTPUT_SAFE = 1 << 1  # the output is driven at the watchdog safe value
    POWER_ON = 1 << 2  # the module (re)started; cleared by the first output write
    INPUT_UNDERRANGE = 1 << 3  # input below 3.6 mA: NE43 failure signal, open loop
    INPUT_OVERRANGE = 1 << 4  # input above 21 mA: NE43 failure signal, short circuit
    INPUT_WIRE_BREAK = 1 << 5  # input below 1 mA: no loop current (open circuit)
    SIMULATED_FAULT = 1 << 8  # simulator only: a fault is being injected


class MilliAmps(NamedTuple):
    """A current converted from raw counts; ``clamped`` if the raw value was outside its limits."""

    ma: float
    clamped: bool


class RawCounts(NamedTuple):
    """A register word converted from mA; ``clamped`` if the current was outside the raw limits."""

    word: int
    clamped: bool


class RawScaling(BaseModel):
    """Linear scaling of an analog channel: raw ``raw_low..raw_high`` <-> ``ma_low..ma_high`` mA.

    ``signed``: the register word holds a two's complement int16 (raw limits then lie in
    -32768..32767). Conversions clamp to the raw limits and say so.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    raw_low: int = Field(0, ge=INT16_MIN, le=UINT16_MAX, description="raw count at ma_low")
    raw_high: int = Field(UINT16_MAX, ge=INT16_MIN, le=UINT16_MAX, description="raw at ma_high")
    ma_low: float = Field(0.0, ge=-100.0, le=100.0, description="current at raw_low, mA")
    ma_high: float = Field(65.535, ge=-100.0, le=100.0, description="current at raw_high, mA")
    signed: bool = Field(False, description="register word is a signed int16")

    @model_validator(mode="after")
    def _limits(self) -> RawScaling:
        lo, hi = (INT16_MIN, INT16_MAX) if self.signed else (0, UINT16_MAX)
        if not lo <= self.raw_low < self.raw_high <= hi:
            raise ValueError(f"need {lo} <= raw_low < raw_high <= {hi}")
        if not self.ma_low < self.ma_high:
            raise ValueError("need ma_low < ma_high")
        return self

    @property
    def ma_per_count(self) -> float:
        return (self.ma_high - self.ma_low) / (self.raw_high - self.raw_low)

    def word_to_raw(self, word: int) -> int:
        """Register word (0..65535) -> raw count (signed if the channel is signed)."""
        word &= UINT16_MAX
        return word - 0x10000 if self.signed and word > INT16_MAX else word

    def raw_to_word(self, raw: int) -> int:
        """Raw count -> register word (0..65535)."""
        return raw & UINT16_MAX

    def raw_to_ma(self, word: int) -> MilliAmps:
        """Register word -> mA, clamped to the raw limits."""
        raw = self.word_to_raw(word)
        clamped_raw = min(max(raw, self.raw_low), self.raw_high)
        ma = self.ma_low + (clamped_raw - self.raw_low) * self.ma_per_count
        return MilliAmps(ma, clamped_raw != raw)

    def ma_to_raw(self, ma: float) -> RawCounts:
        """mA -> register word (rounded to the nearest count), clamped to the raw limits."""
        if not math.isfinite(ma):
            raise ValueError(f"current must be finite, got {ma}")
        raw = round(self.raw_low + (ma - self.ma_low) / self.ma_per_count)
        clamped_raw = min(max(raw, self.raw_low), self.raw_high)
        return RawCounts(self.raw_to_word(clamped_raw), clamped_raw != raw)


MICROAMPS = RawScaling()


def raw_to_ma(word: int, scaling: RawScaling = MICROAMPS) -> MilliAmps:
    """Register word -> mA with ``scaling`` (default raw = uA)."""
    return scaling.raw_to_ma(word)


def ma_to_raw(ma: float, scaling: RawScaling = MICROAMPS) -> RawCounts:
    """mA -> register word with ``scaling`` (default raw = uA)."""
    return scaling.ma_to_raw(ma)


def truth_level_word(level_cm: float) -> int:
    """True level (cm) -> truth register word, 0.01 cm per count, clamped to 0..65535."""
    return _clamp_word(level_cm / TRUTH_LEVEL_CM_PER_COUNT)


def truth_valve_word(valve_pct: float) -> int:
    """Valve stem position (%) -> truth register word, 0.01 % per count, clamped to 0..65535."""
    return _clamp_word(valve_pct / TRUTH_VALVE_PCT_PER_COUNT)


def truth_level_cm(word: int) -> float:
    return word * TRUTH_LEVEL_CM_PER_COUNT


def truth_valve_pct(word: int) -> float:
    return word * TRUTH_VALVE_PCT_PER_COUNT


def _clamp_word(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return min(max(round(value), 0), UINT16_MAX)


class RegisterMap(BaseModel):
    """Addresses (PDU, 0-based), unit id and scalings of the I/O module; see the module docstring.

    ``map_version_hr`` may be ``None`` for a real module that has no such register.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    unit_id: int = Field(DEFAULT_UNIT_ID, ge=1, le=247, description="Modbus unit id")
    level_current_ir: int = Field(LEVEL_CURRENT_IR, ge=0, le=UINT16_MAX)
    status_ir: int = Field(STATUS_IR, ge=0, le=UINT16_MAX)
    output_readback_ir: int = Field(OUTPUT_READBACK_IR, ge=0, le=UINT16_MAX)
    output_current_hr: int = Field(OUTPUT_CURRENT_HR, ge=0, le=UINT16_MAX)
    watchdog_timeout_hr: int = Field(WATCHDOG_TIMEOUT_HR, ge=0, le=UINT16_MAX)
    watchdog_safe_output_hr: int = Field(WATCHDOG_SAFE_OUTPUT_HR, ge=0, le=UINT16_MAX)
    map_version_hr: int | None = Field(MAP_VERSION_HR, ge=0, le=UINT16_MAX)
    truth_level_ir: int = Field(TRUTH_LEVEL_IR, ge=0, le=UINT16_MAX)
    truth_valve_ir: int = Field(TRUTH_VALVE_IR, ge=0, le=UINT16_MAX)
    truth_step_ir: int = Field(TRUTH_STEP_IR, ge=0, le=UINT16_MAX)
    input_scaling: RawScaling = Field(default_factory=RawScaling, description="AI raw <-> mA")
    output_scaling: RawScaling = Field(default_factory=RawScaling, description="AO raw <-> mA")
    output_min_ma: float = Field(0.0, description="lowest output current accepted, mA")
    output_max_ma: float = Field(24.0, description="highest output current accepted, mA")

    @model_validator(mode="after")
    def _consistent(self) -> RegisterMap:
        _check_unique("input register", self.module_inputs() | self.truth_inputs())
        _check_unique("holding register", self.holdings())
        if min(self.truth_inputs().values()) <= max(self.module_inputs().values()) + 1:
            raise ValueError(
                "truth registers must lie above the module's input registers, with a gap"
            )
        s = self.output_scaling
        if not s.ma_low <= self.output_min_ma < self.output_max_ma <= s.ma_high:
            raise ValueError(
                f"output range {self.output_min_ma}-{self.output_max_ma} mA must lie within "
                f"the output scaling {s.ma_low}-{s.ma_high} mA"
            )
        return self

    def module_inputs(self) -> dict[str, int]:
        """Input registers a real module has: name -> address."""
        return {
            "level_current": self.level_current_ir,
            "status": self.status_ir,
            "output_readback": self.output_readback_ir,
        }

    def truth_inputs(self) -> dict[str, int]:
        """Simulator-only input registers: name -> address."""
        return {
            "truth_level": self.truth_level_ir,
            "truth_valve": self.truth_valve_ir,
            "truth_step": self.truth_step_ir,
        }

    def holdings(self) -> dict[str, int]:
        """Holding registers: name -> address (``map_version`` is read-only)."""
        regs = {
            "output_current": self.output_current_hr,
            "watchdog_timeout": self.watchdog_timeout_hr,
            "watchdog_safe_output": self.watchdog_safe_output_hr,
        }
        if self.map_version_hr is not None:
            regs["map_version"] = self.map_version_hr
        return regs

    def output_ma_valid(self, word: int) -> bool:
        """True if ``word`` is an output current the module accepts (within limits, unclamped)."""
        ma, clamped = self.output_scaling.raw_to_ma(word)
        tol = 1e-9  # mA: float rounding of the scaling, far below one count
        return not clamped and self.output_min_ma - tol <= ma <= self.output_max_ma + tol


def _check_unique(table: str, addresses: dict[str, int]) -> None:
    seen: dict[int, str] = {}
    for name, address in addresses.items():
        if address in seen:
            raise ValueError(f"{table} {address} used by both {seen[address]} and {name}")
        seen[address] = name


DEFAULT_MAP = RegisterMap()
