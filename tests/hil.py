"""Shared hardware-in-the-loop fixture: the simulated slave and a controller over real TCP."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from drivers.modbus_io import ModbusIOConfig, ModbusIODevice
from plc_runtime.runtime import Controller, RuntimeConfig, ScanSample
from sim_rig.slave import ClockSpec, SimulatedRig, SlaveConfig

KANO_US = {"S": 45.0, "J": 15.0}


@asynccontextmanager
async def rig_and_controller(
    clock: str,
    seed: int = 1,
    start_level: float | None = 12.0,
    on_scan: Callable[[ScanSample], None] | None = None,
    **config: object,
) -> AsyncIterator[tuple[SimulatedRig, Controller, ModbusIODevice]]:
    """A slave (``clock``, ``seed``, tank starting at ``start_level``) and a connected controller
    built from ``RuntimeConfig(clock=clock, **config)``."""
    slave = SlaveConfig(
        port=0, clock=ClockSpec.parse(clock), seed=seed, initial_level_cm=start_level
    )
    async with SimulatedRig(slave) as rig:
        io = ModbusIODevice(ModbusIOConfig(port=rig.port, timeout_s=0.2), seed=seed)
        await io.connect()
        controller = Controller(
            io,
            RuntimeConfig(clock=clock, **config),  # type: ignore[arg-type]
            on_scan=on_scan,
        )
        try:
            yield rig, controller, io
        finally:
            await io.close()
