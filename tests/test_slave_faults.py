"""Fault specs and the fault injector (sim_rig/faults.py), without the network."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.transmitter import LevelCalibration
from sim_rig.faults import FaultInjector, FaultKind, FaultSpec
from sim_rig.plant import LevelTransmitter, TransmitterParams

LEVEL_CM = 15.0
HEALTHY_MA = LevelCalibration().current_ma(LEVEL_CM)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("open@30", FaultSpec(kind=FaultKind.OPEN, start_s=30.0)),
        ("short:22.5@60+5", FaultSpec(kind=FaultKind.SHORT, value=22.5, start_s=60, duration_s=5)),
        ("drift:-0.02", FaultSpec(kind=FaultKind.DRIFT, value=-0.02)),
        ("silent@20s+5s", FaultSpec(kind=FaultKind.SILENT, start_s=20, duration_s=5)),
        ("leak:0.1@100+50", FaultSpec(kind=FaultKind.LEAK, value=0.1, start_s=100, duration_s=50)),
        ("frozen+10", FaultSpec(kind=FaultKind.FROZEN, duration_s=10)),
    ],
)
def test_fault_specs_parse_and_print(text: str, expected: FaultSpec) -> None:
    spec = FaultSpec.parse(text)
    assert spec == expected
    assert FaultSpec.parse(str(spec)) == spec


@pytest.mark.parametrize(
    "text", ["bogus@1", "open:5.0", "short:20", "frozen:1", "open@-1", "open@1+0", "noise:3", ""]
)
def test_bad_fault_specs_are_rejected(text: str) -> None:
    with pytest.raises(ValueError):  # ValidationError is a ValueError
        FaultSpec.parse(text)


def test_defaults() -> None:
    assert FaultSpec.parse("open").magnitude == 0.0
    assert FaultSpec.parse("short").magnitude == 22.0
    assert FaultSpec.parse("silent").effective_duration_s == 5.0
    assert FaultSpec.parse("restart").effective_duration_s == 1.0
    assert FaultSpec.parse("leak").effective_duration_s is None
    with pytest.raises(ValidationError):
        FaultSpec(kind=FaultKind.OPEN, extra=1)  # type: ignore[call-arg]


def quiet_transmitter() -> LevelTransmitter:
    return LevelTransmitter(params=TransmitterParams(noise_ma=0.0, resolution_ma=0.0))


def test_schedule_starts_and_ends_faults_at_their_times() -> None:
    faults = FaultInjector()
    tx = quiet_transmitter()
    faults.inject(FaultSpec.parse("open@1+2"))
    faults.advance(0.8)
    assert faults.transmitter_current(LEVEL_CM, tx) == pytest.approx(HEALTHY_MA)
    faults.advance(1.0)
    assert faults.is_active(FaultKind.OPEN)
    assert faults.transmitter_current(LEVEL_CM, tx) == 0.0
    faults.advance(3.0)
    assert not faults.any_active
    assert faults.transmitter_current(LEVEL_CM, tx) == pytest.approx(HEALTHY_MA)
    assert [(t, what) for t, what, _ in faults.log] == [(1.0, "start"), (3.0, "end")]


def test_communication_faults_are_handed_to_the_caller() -> None:
    faults = FaultInjector()
    faults.inject(FaultSpec.parse("silent@2+1"))
    assert faults.advance(1.0) == []
    due = faults.advance(2.0)
    assert [s.kind for s in due] == [FaultKind.SILENT]
    assert not faults.any_active


def test_frozen_holds_the_last_output_and_drift_grows() -> None:
    faults = FaultInjector()
    tx = quiet_transmitter()
    first = faults.transmitter_current(LEVEL_CM, tx)
    faults.freeze()
    faults.advance(0.2)
    assert faults.transmitter_current(LEVEL_CM + 5.0, tx) == first
    faults.clear(FaultKind.FROZEN)
    faults.drift(0.01)
    faults.advance(10.2)
    assert faults.transmitter_current(LEVEL_CM, tx) == pytest.approx(HEALTHY_MA + 0.1)


def test_drift_is_limited_by_the_transmitter_output_stage() -> None:
    faults = FaultInjector()
    tx = quiet_transmitter()
    faults.drift(0.5)
    faults.advance(0.0)
    faults.advance(1000.0)
    assert faults.transmitter_current(LEVEL_CM, tx) == pytest.approx(20.5)


def test_latest_wiring_fault_wins_and_clear_all() -> None:
    faults = FaultInjector()
    tx = quiet_transmitter()
    faults.open_circuit(2.0)
    faults.advance(0.2)
    faults.short_circuit(23.0)
    faults.advance(0.4)
    assert faults.transmitter_current(LEVEL_CM, tx) == 23.0
    faults.clear()
    assert faults.transmitter_current(LEVEL_CM, tx) == pytest.approx(HEALTHY_MA)


def test_extra_noise_is_seeded() -> None:
    def samples(seed: int) -> list[float]:
        faults = FaultInjector(seed=seed)
        tx = quiet_transmitter()
        faults.noise(0.05)
        faults.advance(0.0)
        return [faults.transmitter_current(LEVEL_CM, tx) for _ in range(500)]

    a, b = samples(1), samples(1)
    assert a == b
    assert a != samples(2)
    assert float(np.std(a)) == pytest.approx(0.05, rel=0.15)


def test_leak_and_inflow_set_the_disturbance() -> None:
    faults = FaultInjector()
    faults.leak(0.1)
    faults.inflow(0.03)
    faults.advance(0.0)
    assert faults.inflow_disturbance_cm_s == pytest.approx(-0.07)
