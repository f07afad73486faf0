"""Online diagnosis and auto-compensation (issue 15 item 3) on a live controller against the
simulated slave over Modbus TCP in lockstep time."""

from __future__ import annotations

import asyncio
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import pytest
from pydantic import ValidationError

from plc_runtime.control.controller import BlockSpec, Controller
from plc_runtime.diagnosis import DiagnosisSettings, IdentifySettings
from plc_runtime.service.autocompensate import (
    autocompensate,
    diagnose_live,
    diagnose_request,
)
from plc_runtime.service.diagnosis_service import AutocompensateRequest, DiagnoseRequest

from hil import rig_and_controller

DEADBAND = {"S": 30.0, "J": 0.0}  # Kano dead band, rig scenario kano/deadband
SETTLE_SCANS = 5000  # 1000 s: start-up transient over, several 93 s limit cycles recorded
SHORT_SETTLE = 3000  # enough for a verdict, not for a good J estimate
WINDOW = 2500
# a small DE (popsize 8 x 4 parameters, 6 generations): a couple of seconds instead of a minute
FAST = DiagnosisSettings(identify=IdentifySettings(popsize=8, maxiter=6, max_samples=1500))


async def _with_loop_running(c: Controller, coro: Any) -> Any:
    """Run ``coro`` while the controller scans in its own task (as in the service)."""
    task = asyncio.create_task(c.run())
    try:
        return await coro
    finally:
        c.stop()
        await task


def test_requests_are_bounded() -> None:
    with pytest.raises(ValidationError):
        DiagnoseRequest(window_scans=10)
    with pytest.raises(ValidationError):
        DiagnoseRequest(window_scans=2000, colour="red")  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        AutocompensateRequest(tau_fraction=1.5)


async def test_diagnose_says_stiction_on_a_kano_loop_and_autocompensate_keeps_the_knocker() -> None:
    async with rig_and_controller("lockstep", stiction=BlockSpec(name="kano", params=DEADBAND)) as (
        _,
        c,
        _io,
    ):
        too_early = await diagnose_request(c, DiagnoseRequest(window_scans=WINDOW), FAST)
        assert not too_early["ok"] and "only 0 scans" in too_early["reason"]
        await c.run(SETTLE_SCANS)
        events: list[dict[str, Any]] = []
        reply = await diagnose_request(
            c, DiagnoseRequest(window_scans=WINDOW), FAST, events.append, cid="d1"
        )
        assert reply["ok"] and reply["id"] == "d1"
        json.dumps(reply)  # the reply is publishable as it is
        d = reply["diagnosis"]
        assert d["verdict"] == "stiction", d["reason"]
        assert abs(d["identification"]["S"]["value"] - DEADBAND["S"]) < 6.0
        assert [e["phase"] for e in events] == ["diagnose"]

        events.clear()
        request = AutocompensateRequest(window_scans=WINDOW, settle_scans=250)
        result = await _with_loop_running(
            c, autocompensate(c, request, events.append, FAST, cid="a1")
        )
    json.dumps(result)
    assert result["outcome"] == "kept", result["reason"]
    assert result["compensator"]["name"] == "knocker"
    # a = fs = (S + J)/2 of the estimate: the thesis' hand-set knocker for this valve has a = 15
    assert abs(result["compensator"]["params"]["a"] - 15.0) < 3.0
    assert result["var_reduction_pct"] > 80.0
    assert result["verified"]["var"] < 0.2 * result["baseline"]["var"]
    assert c.compensator_spec.name == "knocker"
    phases = [e["phase"] for e in events]
    assert phases == [
        "baseline", "diagnose", "diagnosed", "choose", "apply", "settle", "verify", "keep", "done"
    ]  # fmt: skip
    apply = next(e for e in events if e["phase"] == "apply")
    assert apply["applied_at_scan"] == result["applied_at_scan"] >= SETTLE_SCANS


async def test_autocompensate_rolls_back_when_verification_fails() -> None:
    async with rig_and_controller(
        "lockstep",
        stiction=BlockSpec(name="kano", params=DEADBAND),
        compensator=BlockSpec(name="dither", params={"amplitude": 1.0, "frequency_hz": 0.2}),
    ) as (_, c, _io):
        await c.run(SHORT_SETTLE)
        before = c.compensator_spec
        # a variance reduction of 100 % needs a noise-free loop: the threshold cannot be met
        request = AutocompensateRequest(
            window_scans=WINDOW,
            settle_scans=100,
            verify_scans=500,
            min_var_reduction_pct=100.0,
            require_stiction=False,  # any oscillating loop with an estimate will do here
        )
        events: list[dict[str, Any]] = []
        result = await _with_loop_running(c, autocompensate(c, request, events.append, FAST))
        state = c.state()
    assert result["outcome"] == "rolled_back", result["reason"]
    assert result["var_reduction_pct"] < 100.0
    assert result["rolled_back_at_scan"] > result["applied_at_scan"]
    assert state["compensator"] == {"name": before.name, "params": before.params}
    assert "rollback" in [e["phase"] for e in events]


async def test_healthy_valve_is_not_called_stiction_and_nothing_is_applied() -> None:
    async with rig_and_controller("lockstep") as (_, c, _io):
        await c.run(SHORT_SETTLE)
        d = await diagnose_live(c, 2000, FAST)
        assert d.verdict != "stiction"
        # the same in another process (no GIL shared with the scan task): the same answer
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            d2 = await diagnose_live(c, 2000, FAST, pool)
        assert json.dumps(d2.as_dict(), sort_keys=True) == json.dumps(d.as_dict(), sort_keys=True)
        request = AutocompensateRequest(window_scans=2000)
        result = await autocompensate(c, request, None, FAST)
    assert result["outcome"] == "not_applied"
    assert c.compensator_spec.name == "none"


async def test_the_diagnosis_window_holds_the_valve_command_not_the_pi_output() -> None:
    """With a compensator on, the valve (and the stiction a diagnosis quantifies) receives the
    PI output plus the compensator's part: the history the live diagnosis reads keeps that
    command, as the runtime's recording does in command_pct (the CLI's default OP column)."""
    samples: list[Any] = []
    async with rig_and_controller(
        "lockstep",
        on_scan=samples.append,
        compensator=BlockSpec(name="dither", params={"amplitude": 1.0, "frequency_hz": 0.2}),
    ) as (_, c, _io):
        await c.run(40)
    window = c.history.ordered()[:, -40:]
    command = [s.command_pct for s in samples[-40:]]
    pi_output = [s.op_pct for s in samples[-40:]]
    assert window[2].tolist() == pytest.approx(command)
    assert max(abs(a - b) for a, b in zip(command, pi_output, strict=True)) > 0.5  # dither on
