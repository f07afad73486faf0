"""The soft PLC: one asyncio task scanning read -> check -> PI -> compensator -> stiction -> write.

Per scan (``Controller.scan_once``):

1. install the changes prepared since the last scan (atomically, at this boundary; each is
   acknowledged with ``applied_at_scan``);
2. read the level transmitter (the driver never raises: a failed read is a bad-quality reading);
3. good input: run the chain once and write its stem command to the E/P; bad input: the PI holds
   (no wind-up), an alarm is raised, and the safe action applies (``hold`` the last output,
   ``safe_output`` a fixed value, or ``manual`` at the last output); when good input returns the
   loop resumes bumplessly and the alarm clears;
4. hand the row to the recorder (bounded queue) and keep it in the KPI ring buffer (good scans)
   and in the SP/PV/OP history (every scan) that the online diagnosis reads; a recording
   that stopped on a write error (e.g. a full disk) raises the ``recording_failed`` alarm and its
   reason is in ``health()["recording_error"]``.

The controller's maths always uses the nominal period ``period_s``; the clock mode only changes
how long a scan waits in wall-clock time (``scheduler.ClockMode``).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import structlog
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.signal_check import Quality, Reading
from plc_runtime.blocks import PIController, make_compensator, make_stiction
from plc_runtime.blocks.pi import PIParams
from plc_runtime.control import metrics as M
from plc_runtime.control.chain import ControlChain
from plc_runtime.control.changes import (
    ChangeRejectedError,
    CompensatorChange,
    ModeChange,
    PIChange,
    Prepared,
    SafeActionChange,
    SetpointChange,
    StictionChange,
    check_block_cost,
    prepare,
)
from plc_runtime.control.recorder import Recorder, scan_row
from plc_runtime.control.scheduler import ClockMode, LatenessStats, ScanScheduler

log = structlog.get_logger("plc_runtime")

#: a ``scan_stall`` alarm (raised when the loop was held up a period or more) clears after this
#: many wall-clock seconds of scans without another stall (wall, not simulated: on a scaled
#: clock the period is a few ms and a simulated hold would let the alarm flap)
STALL_ALARM_HOLD_S = 10.0


class IODevice(Protocol):
    """What the scan needs from the I/O module (the Modbus driver implements it)."""

    async def read_level(self) -> Reading: ...

    async def write_output(self, command_pct: float) -> bool: ...


class BlockSpec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str = "none"
    params: dict[str, Any] = Field(default_factory=dict)


class SafeAction(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    action: Literal["hold", "safe_output", "manual"] = "hold"
    output_pct: float = Field(0.0, ge=0.0, le=100.0, description="valve command for safe_output")


class RuntimeConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    period_s: float = Field(0.2, gt=0.0, le=60.0, description="scan period (nominal), s")
    clock: str = Field("realtime", description="realtime | scaled:N | lockstep")
    setpoint_cm: float = Field(15.0, ge=0.0, le=30.0)
    initial_output_pct: float = Field(
        22.5, ge=0.0, le=100.0, description="controller output at start (bumpless)"
    )
    pi: PIParams = Field(default_factory=PIParams)
    stiction: BlockSpec = Field(default_factory=BlockSpec)
    compensator: BlockSpec = Field(default_factory=BlockSpec)
    safe_action: SafeAction = Field(default_factory=SafeAction)
    shutdown_output_pct: float = Field(0.0, ge=0.0, le=100.0)
    kpi_window: int = Field(1000, ge=10, le=1_000_000, description="KPI window, scans")
    history_scans: int = Field(
        6000,
        ge=64,
        le=1_000_000,
        description="SP, PV and OP kept for the online diagnosis (autocompensate.py), scans",
    )
    stem_threshold_pct: float = Field(M.DEFAULT_STEM_THRESHOLD, ge=0.0, le=50.0)

    @property
    def clock_mode(self) -> ClockMode:
        return ClockMode.parse(self.clock)

    @model_validator(mode="after")
    def _blocks_build(self) -> RuntimeConfig:
        """Reject bad clocks and block parameters when the configuration is read."""
        errors = []
        checks: list[tuple[str, Callable[[], object]]] = [
            ("clock", lambda: ClockMode.parse(self.clock)),
            (
                "stiction",
                lambda: check_block_cost(
                    "stiction model",
                    make_stiction(self.stiction.name, 1, **self.stiction.params),
                    self.period_s,
                ),
            ),
            (
                "compensator",
                lambda: check_block_cost(
                    "compensator",
                    make_compensator(
                        self.compensator.name, self.period_s, 1, **self.compensator.params
                    ),
                    self.period_s,
                ),
            ),
        ]
        for name, check in checks:
            try:
                check()
            except (ValueError, TypeError, ArithmeticError) as exc:
                errors.append(f"{name}: {exc}")
        if errors:
            raise ValueError("; ".join(errors))
        return self


@dataclass(frozen=True)
class Ack:
    id: str | None
    ok: bool
    reason: str | None = None
    applied_at_scan: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "ok": self.ok,
            "reason": self.reason,
            "applied_at_scan": self.applied_at_scan,
        }


@dataclass
class _Pending:
    prepared: Prepared
    future: asyncio.Future[Ack]
    id: str | None


class KpiBuffer:
    """Ring buffer of the last ``n`` scans of ``rows`` signals: (error, valve command, stem) for
    the KPIs; (SP, PV, OP) for the online diagnosis."""

    def __init__(self, n: int, rows: int = 3) -> None:
        self.n = n
        self.data = np.zeros((rows, n))
        self.count = 0

    def add(self, *values: float) -> None:
        i = self.count % self.n
        self.data[:, i] = values
        self.count += 1

    def ordered(self) -> np.ndarray:
        if self.count < self.n:
            return self.data[:, : self.count]
        i = self.count % self.n
        return np.concatenate([self.data[:, i:], self.data[:, :i]], axis=1)


@dataclass
class IOCounters:
    read_errors: int = 0
    write_errors: int = 0
    bad_quality_scans: int = 0
    # wall time of each scan's I/O (read the level + write the output): the transport's round
    # trip inside the scan budget (a few ms over RTU at 9600 baud), last 1000 scans
    round_trip_s: deque[float] = field(default_factory=lambda: deque(maxlen=1000))

    def round_trip_summary(self) -> dict[str, float]:
        rt = sorted(self.round_trip_s)
        if not rt:
            return {}
        ms = [x * 1000.0 for x in rt]
        return {
            "io_round_trip_last_ms": self.round_trip_s[-1] * 1000.0,
            "io_round_trip_p50_ms": ms[len(ms) // 2],
            "io_round_trip_p99_ms": ms[min(len(ms) - 1, math.ceil(0.99 * len(ms)) - 1)],
            "io_round_trip_max_ms": ms[-1],
        }


@dataclass
class ScanSample:
    scan: int
    time_s: float
    sp_cm: float
    pv_cm: float
    current_ma: float
    op_pct: float
    command_pct: float
    stem_pct: float
    quality: str
    alarms: tuple[str, ...] = field(default_factory=tuple)
    wall_time: float = 0.0  # Unix time the scan started, s
    lateness_ms: float = 0.0  # how late the scan started against its deadline


class Controller:
    """The live control loop (a batch of one) around an :class:`IODevice`."""

    def __init__(
        self,
        io: IODevice,
        config: RuntimeConfig | None = None,
        recorder: Recorder | None = None,
        on_scan: Callable[[ScanSample], None] | None = None,
    ) -> None:
        self.io = io
        self.config = config or RuntimeConfig()
        c = self.config
        self.dt = c.period_s
        self.chain = ControlChain(self.dt, 1, pi=PIController(self.dt, 1, **c.pi.model_dump()))
        self.setpoint = c.setpoint_cm
        self.chain.reset(c.initial_output_pct, c.setpoint_cm, c.setpoint_cm)
        if c.stiction.name != "none":
            self.chain.set_stiction(c.stiction.name, **c.stiction.params)
        if c.compensator.name != "none":
            self.chain.set_compensator(c.compensator.name, **c.compensator.params)
        self.stiction_spec = c.stiction
        self.compensator_spec = c.compensator
        self.safe_action = c.safe_action
        self.mode: Literal["auto", "manual"] = "auto"
        self.recorder = recorder
        self.on_scan = on_scan
        self.listeners: list[Callable[[ScanSample], None]] = []  # e.g. telemetry; must not block
        self.stats = LatenessStats()
        self.scheduler = ScanScheduler(c.clock_mode.wall_period(self.dt), self.stats)
        self.kpi_buffer = KpiBuffer(c.kpi_window)
        # every scan's SP, PV (NaN on a bad reading) and PI output, for the online diagnosis
        self.history = KpiBuffer(c.history_scans)
        self.io_counters = IOCounters()
        self.scan_count = 0
        self.alarms: dict[str, float] = {}  # alarm name -> simulated time raised
        self.last_output = c.initial_output_pct
        self.last_reading: Reading = Reading(Quality.COMM_ERROR)
        self._input_bad = False
        self._lateness_s = 0.0  # of the scan being run (set by run())
        self._pending: list[_Pending] = []
        self._stop = asyncio.Event()

    # ------------------------------------------------------------------ changes

    def submit(self, change: BaseModel, command_id: str | None = None) -> asyncio.Future[Ack]:
        """Validate a change now and install it at the next scan boundary.

        Returns a future resolved with the :class:`Ack` (``command_id`` is only echoed in it:
        de-duplicating commands by id is :mod:`plc_runtime.service.operations`' job, done once
        there).
        """
        fut: asyncio.Future[Ack] = asyncio.get_running_loop().create_future()
        try:
            prepared = prepare(change, self.dt, self.chain.pi.params)  # type: ignore[arg-type]
        except ChangeRejectedError as exc:
            fut.set_result(Ack(command_id, False, str(exc)))
            return fut
        self._pending.append(_Pending(prepared, fut, command_id))
        return fut

    def _install(self, p: Prepared) -> None:
        ch = p.change
        chain = self.chain
        if isinstance(ch, CompensatorChange):
            assert p.compensator is not None
            chain.install_compensator(p.compensator)
            self.compensator_spec = BlockSpec(name=ch.name, params=ch.params)
        elif isinstance(ch, StictionChange):
            assert p.stiction is not None
            chain.install_stiction(p.stiction)
            self.stiction_spec = BlockSpec(name=ch.model, params=ch.params)
        elif isinstance(ch, SetpointChange):
            self.setpoint = ch.value_cm
        elif isinstance(ch, PIChange):
            assert p.pi_params is not None
            chain.pi.set_gains(**p.pi_params)
        elif isinstance(ch, ModeChange):
            if ch.mode == "manual":
                chain.pi.set_manual(ch.output_pct)
                self.mode = "manual"
            else:
                chain.pi.set_auto()
                self.mode = "auto"
        elif isinstance(ch, SafeActionChange):
            self.safe_action = SafeAction(action=ch.action, output_pct=ch.output_pct or 0.0)

    def _apply_pending(self) -> None:
        pending, self._pending = self._pending, []
        for item in pending:
            try:
                self._install(item.prepared)
                ack = Ack(item.id, True, None, self.scan_count)
                log.info(
                    "change applied", change=item.prepared.change.model_dump(), scan=self.scan_count
                )
            except (ValueError, TypeError) as exc:  # nothing was installed (build came first)
                ack = Ack(item.id, False, str(exc))
            if not item.future.done():
                item.future.set_result(ack)

    # ------------------------------------------------------------------ state

    def state(self) -> dict[str, Any]:
        pi = self.chain.pi.params
        return {
            "setpoint_cm": self.setpoint,
            "mode": self.mode,
            "manual_output_pct": float(self.chain.pi.manual_output[0])
            if self.mode == "manual"
            else None,
            "pi": {"kc": pi.kc, "ti_s": pi.ti_s, "sp_weight": pi.sp_weight},  # type: ignore[attr-defined]
            "compensator": {
                "name": self.compensator_spec.name,
                "params": self.compensator_spec.params,
            },
            "stiction": {"model": self.stiction_spec.name, "params": self.stiction_spec.params},
            "safe_action": self.safe_action.model_dump(),
            "period_s": self.dt,
            "clock": self.config.clock,
            "scan": self.scan_count,
        }

    def kpi(self, window: int | None = None) -> dict[str, float]:
        """Table 7.9 raw metrics over the last ``window`` scans (default: the KPI window)."""
        data = self.kpi_buffer.ordered()
        if window is not None:
            data = data[:, -window:]
        if data.shape[1] < 2:
            return {}
        m = M.window_metrics(data[0], data[1], data[2], self.config.stem_threshold_pct)
        out = {k: float(v) for k, v in m.items()}
        out["samples"] = float(data.shape[1])
        return out

    def health(self) -> dict[str, Any]:
        return {
            **self.stats.summary(),
            "read_errors": self.io_counters.read_errors,
            "write_errors": self.io_counters.write_errors,
            "bad_quality_scans": self.io_counters.bad_quality_scans,
            **self.io_counters.round_trip_summary(),
            "alarms": sorted(self.alarms),
            "recorder_dropped": self.recorder.dropped if self.recorder else 0,
            "recording_error": self.recorder.error if self.recorder else None,
        }

    @property
    def sim_time_s(self) -> float:
        return self.scan_count * self.dt

    # ------------------------------------------------------------------ scanning

    def _raise_alarm(self, name: str) -> None:
        if name not in self.alarms:
            self.alarms[name] = self.sim_time_s
            log.warning("alarm raised", alarm=name, scan=self.scan_count)

    def _clear_alarm(self, name: str) -> None:
        if self.alarms.pop(name, None) is not None:
            log.info("alarm cleared", alarm=name, scan=self.scan_count)

    def _input_alarms(self, reading: Reading) -> None:
        if reading.good:
            for name in [a for a in self.alarms if a.startswith("input_")]:
                self._clear_alarm(name)
        else:
            for name in [a for a in self.alarms if a.startswith("input_")]:
                if name != f"input_{reading.quality.value}":
                    self._clear_alarm(name)
            self._raise_alarm(f"input_{reading.quality.value}")

    async def scan_once(self) -> ScanSample:
        wall_time = time.time()
        self._apply_pending()
        t_io = time.perf_counter()
        reading = await self.io.read_level()
        read_s = time.perf_counter() - t_io
        if reading.quality in (Quality.COMM_ERROR, Quality.TIMEOUT):
            self.io_counters.read_errors += 1
        self.last_reading = reading
        self._input_alarms(reading)
        chain = self.chain
        if reading.good:
            assert reading.level_cm is not None
            if self._input_bad:
                self._resume()
            r = chain.scan(self.setpoint, reading.level_cm)
            output = float(r.stem[0])
            pv = reading.level_cm
        else:
            self.io_counters.bad_quality_scans += 1
            if not self._input_bad:
                self._enter_safe_state()
            chain.pi.hold()
            output = self._safe_output()
            pv = math.nan
        self._input_bad = not reading.good
        t_io = time.perf_counter()
        ok = await self.io.write_output(output)
        self.io_counters.round_trip_s.append(read_s + time.perf_counter() - t_io)
        if ok:
            self.last_output = output
            self._clear_alarm("output_write_failed")
        else:
            self.io_counters.write_errors += 1
            self._raise_alarm("output_write_failed")
        if self.recorder is not None and self.recorder.error is not None:
            self._raise_alarm("recording_failed")
        else:
            self._clear_alarm("recording_failed")
        sample = ScanSample(
            self.scan_count,
            self.sim_time_s,
            self.setpoint,
            pv,
            reading.current_ma if reading.current_ma is not None else math.nan,
            float(chain.op[0]),
            float(chain.command[0]),
            output,
            reading.quality.value,
            tuple(self.alarms),
            wall_time,
            self._lateness_s * 1e3,
        )
        if reading.good:
            self.kpi_buffer.add(self.setpoint - pv, float(chain.command[0]), output)
        # the valve command, not the PI output: with a compensator on, the valve (and the
        # stiction a diagnosis quantifies) sees the PI output plus the compensator's part
        self.history.add(self.setpoint, pv, float(chain.command[0]))
        if self.recorder is not None:
            self.recorder.record(
                scan_row(
                    sample,
                    mode=self.mode,
                    compensator=self.compensator_spec.name,
                    stiction=self.stiction_spec.name,
                )
            )
        if self.on_scan is not None:
            self.on_scan(sample)
        for listener in self.listeners:
            listener(sample)
        self.scan_count += 1
        return sample

    def _enter_safe_state(self) -> None:
        action = self.safe_action.action
        log.warning(
            "input bad: safe action", action=action, quality=self.last_reading.quality.value
        )
        if action == "manual" and self.mode != "manual":
            self.chain.pi.set_manual(float(self.chain.op[0]))
            self.mode = "manual"

    def _safe_output(self) -> float:
        if self.safe_action.action == "safe_output":
            return self.safe_action.output_pct
        return self.last_output

    def _resume(self) -> None:
        """Good input again: continue bumplessly. Under ``hold`` the chain kept its state and the
        PI re-seeds its integral from the held output; after a ``safe_output`` every stage is
        first made to agree with the safe value the valve was driven to."""
        if self.safe_action.action == "safe_output":
            self.chain.force_output(self.last_output)
        log.info("input good again: resuming", scan=self.scan_count)

    async def run(self, scans: int | None = None) -> None:
        """Scan until ``stop()`` (or ``scans`` scans)."""
        lockstep = self.config.clock_mode.kind == "lockstep"
        done = 0
        stats = self.scheduler.stats
        overruns = stats.overruns
        quiet = 0  # scans since the last stall
        wall_period = self.scheduler.period
        hold = max(10, round(STALL_ALARM_HOLD_S / wall_period)) if wall_period > 0 else 10
        while not self._stop.is_set() and (scans is None or done < scans):
            self._lateness_s = await self.scheduler.next_scan()
            if stats.overruns != overruns:  # the loop was held up for a period or more
                overruns = stats.overruns
                quiet = 0
                if "scan_stall" not in self.alarms:
                    log.warning("scan loop stalled", stall_ms=round(stats.last_stall_s * 1e3, 1))
                self._raise_alarm("scan_stall")
            elif "scan_stall" in self.alarms:
                quiet += 1
                if quiet >= hold:
                    self._clear_alarm("scan_stall")
            started = time.monotonic()
            sample = await self.scan_once()
            self.scheduler.scan_done(started)
            done += 1
            if lockstep and sample.quality != Quality.GOOD.value:
                await asyncio.sleep(0.01)  # a dead slave must not turn lockstep into a spin

    def stop(self) -> None:
        self._stop.set()

    async def shutdown(self) -> None:
        """Drive the output to the configured shutdown value and flush the recording."""
        await self.io.write_output(self.config.shutdown_output_pct)
        if self.recorder is not None:
            # inside systemd's TimeoutStopSec (5 s in deploy/): a writer still busy after 3 s is
            # reported as a failed recording with its rows counted, not killed mid-row
            self.recorder.close(timeout=3.0)
            if self.recorder.error is not None:
                log.error(
                    "the recording failed",
                    path=str(self.recorder.path),
                    error=self.recorder.error,
                    rows=self.recorder.written,
                    dropped=self.recorder.dropped,
                )
