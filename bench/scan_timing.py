"""Sections 1 and 5: scan timing of the real Controller against the slave over TCP, against the
bare baselines at the same rate, and the Controller process's CPU and RSS.

Per rate, one slave process (plant step = scan period) and four worker processes
(:mod:`bench.scan_worker`): the controller, the bare thread, the bare asyncio loop and the
project's hybrid scheduler with an empty scan. By default they run *concurrently*, so the host's
stalls and the other load on this shared machine hit the controller and its baselines in the same
seconds; ``--sequential`` runs them one after the other instead.
"""

from __future__ import annotations

import time
from typing import Any

from .common import Entry, conditions, cpu_ticks, python_cmd, run_workers, slave

RATES = (5.0, 100.0, 500.0)
P50_TARGET_US = 200.0
P99_FACTOR = 1.2
CPU_TARGET_PCT = 2.0
RSS_TARGET_MB = 80.0
KINDS = ("controller", "thread", "asyncio", "hybrid")
BASE_THREAD = "bare thread, time.sleep to absolute deadlines (no I/O)"
BASE_ASYNCIO = "bare asyncio loop, plain asyncio.sleep to absolute deadlines (no I/O)"


def worker_cmd(
    kind: str,
    rate: float,
    seconds: float,
    port: int = 0,
    options_json: str = "{}",
    raw: bool = False,
) -> list[str]:
    cmd = python_cmd(
        "bench.scan_worker",
        kind,
        "--rate",
        f"{rate:g}",
        "--seconds",
        f"{seconds:g}",
        "--port",
        str(port),
        "--options",
        options_json,
    )
    return [*cmd, "--raw"] if raw else cmd


def rate_label(rate: float) -> str:
    return f"{rate:g}hz"


def run(
    seconds: float,
    rates: tuple[float, ...] = RATES,
    concurrent: bool = True,
    io_floor_us: float | None = None,
) -> tuple[list[Entry], dict[str, Any]]:
    entries: list[Entry] = []
    raw: dict[str, Any] = {}
    for rate in rates:
        period = 1.0 / rate
        mode = "concurrent" if concurrent else "sequential"
        print(f"  scan timing {rate:g} Hz, {seconds:g} s, {mode} ...", flush=True)
        with slave(period) as (port, pid):
            c0, w0 = cpu_ticks(pid), time.monotonic()
            cmds = [worker_cmd(k, rate, seconds, port) for k in KINDS]
            ctrl, thr, aio, hyb = run_workers(cmds, concurrent, timeout_s=4 * seconds + 120)
            c1, w1 = cpu_ticks(pid), time.monotonic()
        slave_cpu = 100.0 * (c1 - c0) / (w1 - w0) if c0 is not None and c1 is not None else None
        raw[rate_label(rate)] = {
            "controller": ctrl,
            "thread": thr,
            "asyncio": aio,
            "hybrid": hyb,
            "slave_cpu_pct": slave_cpu,
        }
        entries += _entries(rate, seconds, mode, ctrl, thr, aio, hyb, slave_cpu, io_floor_us)
    return entries, raw


def _entries(
    rate: float,
    seconds: float,
    mode: str,
    ctrl: dict[str, Any],
    thr: dict[str, Any],
    aio: dict[str, Any],
    hyb: dict[str, Any],
    slave_cpu: float | None,
    io_floor_us: float | None,
) -> list[Entry]:
    r = rate_label(rate)
    period = 1.0 / rate
    h = ctrl["scheduler_health"]
    cond = conditions(
        event_loop=ctrl["event_loop"],
        scan_period_s=period,
        schedule=mode,
        seconds=seconds,
        scans=ctrl["scans"],
        baseline_scans={"thread": thr["scans"], "asyncio": aio["scans"], "hybrid": hyb["scans"]},
    )
    in_target = rate in (5.0, 100.0)
    p99_ratio = ctrl["p99_us"] / thr["p99_us"] if thr["p99_us"] else None
    e = [
        Entry(
            f"scan.{r}.lateness_p50",
            ctrl["p50_us"],
            "µs",
            BASE_THREAD,
            thr["p50_us"],
            cond,
            target=f"<= {P50_TARGET_US:g} µs",
            meets_target=ctrl["p50_us"] <= P50_TARGET_US,
            note="Controller (PI -> knocker -> Kano) via ModbusIODevice, hybrid wait",
        ),
        Entry(
            f"scan.{r}.lateness_p99",
            ctrl["p99_us"],
            "µs",
            BASE_THREAD,
            thr["p99_us"],
            cond,
            target=f"<= {P99_FACTOR:g}x baseline" if in_target else None,
            meets_target=(p99_ratio is not None and p99_ratio <= P99_FACTOR) if in_target else None,
        ),
        Entry(f"scan.{r}.lateness_max", ctrl["max_us"], "µs", BASE_THREAD, thr["max_us"], cond),
        Entry(
            f"scan.{r}.overruns",
            ctrl["overrun_pct"],
            "% of scans",
            BASE_THREAD,
            thr["overrun_pct"],
            cond,
            target="<= baseline" if in_target else None,
            meets_target=ctrl["overrun_pct"] <= thr["overrun_pct"] if in_target else None,
            note=f"{ctrl['overruns']:.0f} of {ctrl['scans']:.0f} scans started >= 1 period "
            f"late (baseline {thr['overruns']:.0f} of {thr['scans']:.0f})",
        ),
        Entry(
            f"scan.{r}.late_over_1ms",
            ctrl["share_over_1ms_pct"],
            "% of scans",
            BASE_THREAD,
            thr["share_over_1ms_pct"],
            cond,
        ),
        Entry(
            f"scan.{r}.lateness_p50.vs_asyncio",
            ctrl["p50_us"],
            "µs",
            BASE_ASYNCIO,
            aio["p50_us"],
            cond,
        ),
        Entry(
            f"scan.{r}.lateness_p99.vs_asyncio",
            ctrl["p99_us"],
            "µs",
            BASE_ASYNCIO,
            aio["p99_us"],
            cond,
        ),
        Entry(
            f"scan.{r}.hybrid_wait.lateness_p50",
            hyb["p50_us"],
            "µs",
            BASE_ASYNCIO,
            aio["p50_us"],
            cond,
            note=f"project ScanScheduler, empty scan: gain "
            f"{aio['p50_us'] / hyb['p50_us']:.1f}x on the median; p90 {hyb['p90_us']:.0f}"
            f" vs {aio['p90_us']:.0f} µs",
        ),
        Entry(
            f"scan.{r}.scan_duration_p50",
            ctrl["duration_p50_us"],
            "µs",
            "bare pymodbus read + write, p50 (section modbus)" if io_floor_us else None,
            io_floor_us,
            cond,
            note=f"scan body: read -> chain -> write; p99 {ctrl['duration_p99_us']:.0f} µs; "
            f"scheduler's own stats: {h['overruns']:.0f} overruns, "
            f"{h['read_errors']} read / {h['write_errors']} write errors; GC: "
            f"{sum(ctrl['gc']['collections'])} collections, {ctrl['gc']['in_scan']} inside scans",
        ),
    ]
    cpu_target = rate == 5.0
    slave_note = f"; slave process {slave_cpu:.1f} %" if slave_cpu is not None else ""
    e += [
        Entry(
            f"controller.{r}.cpu",
            ctrl["cpu_pct"],
            "% of one core",
            "project ScanScheduler, empty scan (same rate)",
            hyb["cpu_pct"],
            cond,
            target=f"<= {CPU_TARGET_PCT:g} %" if cpu_target else None,
            meets_target=ctrl["cpu_pct"] <= CPU_TARGET_PCT if cpu_target else None,
            note="Controller process without MQTT (process_time / wall)" + slave_note,
        ),
        Entry(
            f"controller.{r}.rss",
            ctrl["rss_mb"],
            "MB",
            "bare thread process (same interpreter + imports)",
            thr["rss_mb"],
            cond,
            target=f"<= {RSS_TARGET_MB:g} MB" if cpu_target else None,
            meets_target=ctrl["rss_mb"] <= RSS_TARGET_MB if cpu_target else None,
            note=f"VmRSS at the end; VmHWM {ctrl['hwm_mb']:.1f} MB",
        ),
    ]
    return e
