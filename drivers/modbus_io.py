"""Modbus TCP driver for the tank's analog I/O module (pymodbus async client).

* ``read_level()`` reads the transmitter register and returns a :class:`Reading` with a quality;
  it never raises: a failed request is a bad-quality reading (``comm_error`` or ``timeout``).
* ``write_output(pct)`` writes the E/P current for a valve command; returns False on failure.
* Connection loss is handled by a background task that reconnects with exponential backoff and
  jitter; while disconnected, requests fail immediately (the scan never waits for a reconnect).
  pymodbus' own reconnect is switched off (``reconnect_delay=0``) so there is one policy.
* Register addresses and raw <-> mA scalings come from :class:`drivers.registers.RegisterMap`,
  the same map the simulated slave serves.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from collections.abc import Awaitable
from typing import Any, TypeVar

import structlog
from pydantic import BaseModel, ConfigDict, Field
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from .registers import RegisterMap
from .signal_check import Quality, Reading, SignalChecker, SignalCheckParams
from .transmitter import EPConverter, LevelCalibration

log = structlog.get_logger("drivers.modbus_io")
T = TypeVar("T")


class ConnectionLostError(OSError):
    """The peer closed the connection while a request was in flight."""


class ModbusIOConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", min_length=1)
    port: int = Field(5020, ge=1, le=65535)
    timeout_s: float = Field(0.5, gt=0.0, le=30.0, description="per-request timeout")
    reconnect_min_s: float = Field(0.1, gt=0.0, le=60.0, description="first reconnect delay")
    reconnect_max_s: float = Field(5.0, gt=0.0, le=600.0, description="longest reconnect delay")
    reconnect_jitter: float = Field(0.2, ge=0.0, le=1.0, description="+/- fraction of the delay")
    register_map: RegisterMap = Field(default_factory=RegisterMap)
    calibration: LevelCalibration = Field(default_factory=LevelCalibration)
    signal_check: SignalCheckParams = Field(default_factory=SignalCheckParams)
    ep: EPConverter = Field(default_factory=EPConverter)


class ModbusIODevice:
    """The I/O module as the scan loop sees it (implements ``plc_runtime.runtime.IODevice``)."""

    def __init__(self, config: ModbusIOConfig | None = None, seed: int | None = None) -> None:
        self.config = config or ModbusIOConfig()
        c = self.config
        self.map = c.register_map
        self.checker = SignalChecker(c.calibration, c.signal_check)
        self._rng = random.Random(seed)
        self._inflight: asyncio.Future[Any] | None = None
        self._client = self._new_client()
        self._reconnect_task: asyncio.Task[None] | None = None
        self._closed = False
        self.reconnects = 0
        self.connect_failures = 0

    def _new_client(self) -> AsyncModbusTcpClient:
        c = self.config
        return AsyncModbusTcpClient(
            c.host,
            port=c.port,
            timeout=c.timeout_s,
            retries=0,
            reconnect_delay=0,
            reconnect_delay_max=0,
            trace_connect=self._on_connection_change,
        )

    def _on_connection_change(self, connected: bool) -> None:
        # pymodbus leaves a request in flight until its timeout when the peer closes the
        # connection; cancel it so the scan sees the loss at once
        if not connected and self._inflight is not None and not self._inflight.done():
            self._inflight.cancel()

    async def _request(self, coro: Awaitable[T]) -> T:
        task = asyncio.ensure_future(coro)
        self._inflight = task
        try:
            return await task
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                raise
            raise ConnectionLostError("connection lost during the request") from None
        finally:
            self._inflight = None

    @property
    def connected(self) -> bool:
        return bool(self._client.connected)

    async def connect(self) -> bool:
        """Try once to connect; on failure the background reconnect takes over."""
        ok = await self._try_connect()
        if not ok:
            self._start_reconnect()
        return ok

    async def _try_connect(self) -> bool:
        try:
            ok = bool(await self._client.connect())
        except (OSError, ModbusException):
            ok = False
        if not ok:
            self.connect_failures += 1
        return ok

    def _start_reconnect(self) -> None:
        if self._closed or (self._reconnect_task and not self._reconnect_task.done()):
            return
        self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())

    def backoff_delays(self) -> list[float]:
        """The first reconnect delays (for docs and tests): doubling, capped, jittered."""
        c = self.config
        delays, d = [], c.reconnect_min_s
        for _ in range(8):
            delays.append(self._jittered(d))
            d = min(d * 2, c.reconnect_max_s)
        return delays

    def _jittered(self, delay: float) -> float:
        j = self.config.reconnect_jitter
        return delay * (1.0 + self._rng.uniform(-j, j))

    async def _reconnect(self) -> None:
        c = self.config
        delay = c.reconnect_min_s
        while not self._closed:
            await asyncio.sleep(self._jittered(delay))
            self._client.close()
            self._client = self._new_client()
            if await self._try_connect():
                self.reconnects += 1
                log.info("I/O device reconnected", host=c.host, port=c.port)
                return
            delay = min(delay * 2, c.reconnect_max_s)

    def _lost(self, what: str, exc: BaseException | None) -> None:
        if self.connected or not self._reconnect_task or self._reconnect_task.done():
            log.warning("I/O request failed", request=what, error=str(exc) if exc else "")
        self._client.close()
        self._start_reconnect()

    async def read_level(self) -> Reading:
        if not self.connected:
            self._start_reconnect()
            return self.checker.failure(Quality.COMM_ERROR)
        try:
            rr = await self._request(
                self._client.read_input_registers(
                    self.map.level_current_ir, count=1, device_id=self.map.unit_id
                )
            )
        except ModbusException as exc:
            timeout = "timeout" in str(exc).lower() or "no response" in str(exc).lower()
            self._lost("read", exc)
            return self.checker.failure(Quality.TIMEOUT if timeout else Quality.COMM_ERROR)
        except OSError as exc:
            self._lost("read", exc)
            return self.checker.failure(Quality.COMM_ERROR)
        if rr.isError() or not getattr(rr, "registers", None):
            return self.checker.failure(Quality.COMM_ERROR)
        word = int(rr.registers[0])
        ma, _ = self.map.input_scaling.raw_to_ma(word)
        return self.checker.check(ma, word)

    def output_word(self, command_pct: float) -> int:
        ma = self.config.ep.current_ma(min(max(command_pct, 0.0), 100.0))
        ma = min(max(ma, self.map.output_min_ma), self.map.output_max_ma)
        return self.map.output_scaling.ma_to_raw(ma).word

    async def write_output(self, command_pct: float) -> bool:
        if not self.connected:
            self._start_reconnect()
            return False
        try:
            wr = await self._request(
                self._client.write_register(
                    self.map.output_current_hr,
                    self.output_word(command_pct),
                    device_id=self.map.unit_id,
                )
            )
        except ModbusException as exc:
            self._lost("write", exc)
            return False
        except OSError as exc:
            self._lost("write", exc)
            return False
        return not wr.isError()

    async def close(self) -> None:
        self._closed = True
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reconnect_task
        self._client.close()
