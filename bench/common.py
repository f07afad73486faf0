"""Shared pieces of the benchmark: result entries, conditions, statistics, processes."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

REPO = Path(__file__).resolve().parent.parent


def conditions(
    event_loop: str | None = None, scan_period_s: float | None = None, **extra: Any
) -> dict[str, Any]:
    """The conditions of one measurement (taken when it finishes)."""
    return {
        "python": platform.python_version(),
        "event_loop": event_loop,
        "scan_period_s": scan_period_s,
        "load_avg": [round(x, 2) for x in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        **extra,
    }


@dataclass
class Entry:
    """One result: ``ratio = value / baseline_value`` (None when either is missing or 0)."""

    name: str
    value: float | None
    unit: str
    baseline_name: str | None
    baseline_value: float | None
    conditions: dict[str, Any]
    target: str | None = None
    meets_target: bool | None = None
    note: str = ""
    status: str = "ok"  # ok | skipped | failed
    ratio: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        v, b = self.value, self.baseline_value
        if v is not None and b is not None and b != 0 and np.isfinite(v) and np.isfinite(b):
            self.ratio = v / b

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ratio"] = self.ratio
        return d


def skipped(name: str, reason: str, unit: str = "") -> Entry:
    print(f"{name}: {reason}", flush=True)
    return Entry(name, None, unit, None, None, conditions(), note=reason, status="skipped")


# ---------------------------------------------------------------------------- statistics


def pct(values: Sequence[float] | NDArray[np.float64], q: float) -> float:
    """Nearest-rank percentile (as in shared/limits.md); nan for no data."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return float("nan")
    return float(np.percentile(a, q, method="inverted_cdf"))


def lateness_summary(late_s: Sequence[float], period_s: float, overruns: int) -> dict[str, float]:
    """Lateness statistics in µs; ``overruns`` = scans that started a period or more late."""
    a = np.asarray(late_s, dtype=float) * 1e6
    n = int(a.size)
    return {
        "scans": float(n),
        "p50_us": pct(a, 50),
        "p90_us": pct(a, 90),
        "p99_us": pct(a, 99),
        "max_us": float(a.max()) if n else float("nan"),
        "share_over_1ms_pct": float((a > 1000.0).mean() * 100) if n else float("nan"),
        "overruns": float(overruns),
        "overrun_pct": 100.0 * overruns / n if n else float("nan"),
    }


def duration_summary(dur_s: Sequence[float], prefix: str = "duration") -> dict[str, float]:
    a = np.asarray(dur_s, dtype=float) * 1e6
    return {
        f"{prefix}_p50_us": pct(a, 50),
        f"{prefix}_p99_us": pct(a, 99),
        f"{prefix}_max_us": float(a.max()) if a.size else float("nan"),
    }


# ---------------------------------------------------------------------------- /proc


def rss_kb(pid: int | str = "self") -> dict[str, int]:
    """VmRSS and VmHWM of a process, kB."""
    out: dict[str, int] = {}
    with contextlib.suppress(OSError), open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(rest.split()[0])
    return out


def cpu_ticks(pid: int) -> float | None:
    """utime + stime of a process in seconds (None if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    hz = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / hz


# ---------------------------------------------------------------------------- processes


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(
    port: int, timeout_s: float = 15.0, proc: subprocess.Popen[bytes] | None = None
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening on {port}")
        with socket.socket() as s:
            try:
                s.connect(("127.0.0.1", port))
                return
            except OSError:
                time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout_s} s")


def python_cmd(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def stop(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """Stop a child we started (SIGTERM, then SIGKILL), by its own handle."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)


@contextlib.contextmanager
def slave(dt_s: float, cpus: Sequence[int] | None = None) -> Iterator[tuple[int, int]]:
    """The simulated rig (``sim-rig serve``, real-time clock, plant step ``dt_s``) in its own
    process; yields (port, pid)."""
    port = free_port()
    cmd = python_cmd(
        "sim_rig.cli",
        "serve",
        "--port",
        str(port),
        "--clock",
        "realtime",
        "--dt",
        f"{dt_s:g}",
        "--log-level",
        "error",
        "--status-every",
        "0",
    )
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        if cpus is not None:
            os.sched_setaffinity(proc.pid, set(cpus))
        wait_for_port(port, proc=proc)
        yield port, proc.pid
    finally:
        stop(proc)
        if proc.stderr is not None:
            err = proc.stderr.read().decode(errors="replace").strip()
            proc.stderr.close()
            if err:
                print(f"  (slave stderr: {err[-400:]})", file=sys.stderr)


def run_workers(cmds: list[list[str]], concurrent: bool, timeout_s: float) -> list[dict[str, Any]]:
    """Run worker commands (``python -m bench.scan_worker ...``); each gets ``--out FILE`` appended
    and writes its JSON result there. stderr goes to a file too, so a chatty child can never block
    on a full pipe while it is being timed."""
    with tempfile.TemporaryDirectory(prefix="tankrig-bench-") as tmp:
        outs = [Path(tmp) / f"w{i}.json" for i in range(len(cmds))]
        errs = [Path(tmp) / f"w{i}.err" for i in range(len(cmds))]
        results: list[dict[str, Any]] = []
        if concurrent:
            procs = [_spawn(c, o, e) for c, o, e in zip(cmds, outs, errs, strict=True)]
            for p, o, e in zip(procs, outs, errs, strict=True):
                results.append(_collect(p, o, e, timeout_s))
        else:
            for c, o, e in zip(cmds, outs, errs, strict=True):
                results.append(_collect(_spawn(c, o, e), o, e, timeout_s))
        return results


def _spawn(cmd: list[str], out: Path, err: Path) -> subprocess.Popen[bytes]:
    with err.open("wb") as ef:
        return subprocess.Popen(
            [*cmd, "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=ef
        )


def _collect(p: subprocess.Popen[bytes], out: Path, err: Path, timeout_s: float) -> dict[str, Any]:
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        stop(p)
    if p.returncode != 0 or not out.exists():
        tail = err.read_text(errors="replace")[-2000:] if err.exists() else ""
        raise RuntimeError(f"worker {p.args!r} failed ({p.returncode}): {tail}")
    result: dict[str, Any] = json.loads(out.read_text())
    return result
