"""Register map and raw <-> mA scaling (drivers/registers.py)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from drivers.registers import (
    DEFAULT_MAP,
    LEVEL_CURRENT_IR,
    OUTPUT_CURRENT_HR,
    TRUTH_LEVEL_IR,
    ModuleStatus,
    RawScaling,
    RegisterMap,
    ma_to_raw,
    modicon_holding,
    modicon_input,
    raw_to_ma,
    truth_level_cm,
    truth_level_word,
    truth_valve_pct,
    truth_valve_word,
)


def test_default_map_is_the_documented_one() -> None:
    m = DEFAULT_MAP
    assert m.unit_id == 1
    assert m.level_current_ir == LEVEL_CURRENT_IR == 0
    assert m.output_current_hr == OUTPUT_CURRENT_HR == 0
    assert m.truth_level_ir == TRUTH_LEVEL_IR == 100
    assert modicon_input(m.level_current_ir) == 30001
    assert modicon_holding(m.output_current_hr) == 40001
    assert m.module_inputs() == {"level_current": 0, "status": 1, "output_readback": 2}
    assert m.holdings() == {
        "output_current": 0,
        "watchdog_timeout": 1,
        "watchdog_safe_output": 2,
        "map_version": 3,
    }


def test_default_scaling_is_microamps_and_represents_fault_currents() -> None:
    assert ma_to_raw(17.54) == (17540, False)
    assert ma_to_raw(3.0) == (3000, False)
    assert ma_to_raw(22.0) == (22000, False)
    assert raw_to_ma(17540).ma == pytest.approx(17.54)
    assert raw_to_ma(65535) == pytest.approx((65.535, False))


def test_out_of_range_values_are_clamped_and_flagged() -> None:
    assert ma_to_raw(-1.0) == (0, True)
    assert ma_to_raw(70.0) == (65535, True)
    with pytest.raises(ValueError):
        ma_to_raw(float("nan"))


def test_a_real_module_scaling_0_to_32760_for_4_to_20_ma() -> None:
    s = RawScaling(raw_low=0, raw_high=32760, ma_low=4.0, ma_high=20.0)
    assert s.ma_to_raw(12.0) == (16380, False)
    assert s.ma_to_raw(22.0) == (32760, True)  # a short circuit saturates the channel
    assert s.raw_to_ma(32767) == pytest.approx((20.0, True))
    assert s.raw_to_ma(0).ma == pytest.approx(4.0)


def test_signed_channel_round_trips_negative_counts() -> None:
    s = RawScaling(raw_low=-27648, raw_high=27648, ma_low=-20.0, ma_high=20.0, signed=True)
    word = s.ma_to_raw(-10.0).word
    assert word == (-13824) & 0xFFFF
    assert s.raw_to_ma(word).ma == pytest.approx(-10.0)


def test_bad_scalings_and_maps_are_rejected() -> None:
    with pytest.raises(ValidationError):
        RawScaling(raw_low=100, raw_high=100)
    with pytest.raises(ValidationError):
        RawScaling(raw_low=-5, raw_high=100)  # negative counts need signed=True
    with pytest.raises(ValidationError):
        RegisterMap(status_ir=0)  # collides with the level current
    with pytest.raises(ValidationError):
        RegisterMap(truth_level_ir=3)  # truth block must be separate from the module's
    with pytest.raises(ValidationError):
        RegisterMap(output_scaling=RawScaling(ma_high=20.0))  # 24 mA not representable
    with pytest.raises(ValidationError):
        RegisterMap(foo=1)  # type: ignore[call-arg]


def test_map_loads_from_a_config_table() -> None:
    table = {
        "unit_id": 3,
        "input_scaling": {"raw_high": 32760, "ma_high": 20.0},
        "output_scaling": {"raw_high": 32760, "ma_high": 24.0},
    }
    m = RegisterMap.model_validate(table)
    assert m.unit_id == 3
    assert m.input_scaling.ma_to_raw(20.0).word == 32760


def test_output_validity() -> None:
    assert DEFAULT_MAP.output_ma_valid(24000)
    assert DEFAULT_MAP.output_ma_valid(0)
    assert not DEFAULT_MAP.output_ma_valid(24001)


def test_truth_words() -> None:
    assert truth_level_word(15.004) == 1500
    assert truth_level_cm(1500) == pytest.approx(15.0)
    assert truth_valve_word(22.47) == 2247
    assert truth_valve_pct(10000) == pytest.approx(100.0)
    assert truth_level_word(-1.0) == 0
    assert truth_level_word(float("nan")) == 0


def test_status_flags_are_distinct_bits() -> None:
    values = [int(f) for f in ModuleStatus]
    assert all(v & (v - 1) == 0 for v in values)
    assert len(set(values)) == len(values)
