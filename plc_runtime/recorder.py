"""Scan recording: one CSV row per scan, written by a background thread.

The scan hands each row to a bounded queue without waiting (a full queue drops the row and
counts it, the loop never blocks on the disk). The writer thread writes line-buffered CSV, so a
killed process leaves a readable file that ends with the last complete line, and rotates the
file when it grows past ``max_bytes`` (``run.csv`` -> ``run.csv.1`` -> ...; ``backups`` kept).
"""

from __future__ import annotations

import csv
import os
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

COLUMNS = (
    "time_s",
    "scan",
    "sp_cm",
    "pv_cm",
    "current_ma",
    "op_pct",
    "command_pct",
    "stem_pct",
    "quality",
    "alarms",
    "mode",
    "compensator",
    "stiction",
)

Row = tuple[float, int, float, float, float, float, float, float, str, str, str, str, str]
_STOP = object()


class Recorder:
    def __init__(
        self,
        path: Path | str,
        max_bytes: int = 50_000_000,
        backups: int = 5,
        queue_size: int = 10_000,
    ) -> None:
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.backups = backups
        self.dropped = 0
        self.written = 0
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = None
        self._writer: csv.writer | None = None  # type: ignore[valid-type]
        self._open()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _open(self) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._file = open(self.path, "a", buffering=1, encoding="utf-8", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._file, lineterminator="\n")
        if new:
            self._writer.writerow(COLUMNS)

    def _rotate(self) -> None:
        assert self._file is not None
        self._file.close()
        for i in range(self.backups - 1, 0, -1):
            src = self.path.with_name(f"{self.path.name}.{i}")
            if src.exists():
                os.replace(src, self.path.with_name(f"{self.path.name}.{i + 1}"))
        if self.backups > 0:
            os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))
        else:
            self.path.unlink()
        self._open()

    def record(self, row: Row) -> None:
        """Hand a row to the writer; never blocks (drops and counts when the queue is full)."""
        try:
            self._queue.put_nowait(row)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                break
            assert self._writer is not None and self._file is not None
            row = item if isinstance(item, tuple) else ()
            # time to the millisecond at any run length; signals to 6 significant digits
            self._writer.writerow(
                [
                    f"{v:.3f}" if i == 0 else f"{v:.6g}" if isinstance(v, float) else v
                    for i, v in enumerate(row)
                ]
            )
            self.written += 1
            if self.max_bytes and self._file.tell() >= self.max_bytes:
                self._rotate()

    def close(self, timeout: float = 2.0) -> None:
        """Flush everything queued and close the file."""
        if not self._thread.is_alive():
            return
        self._queue.put(_STOP)
        self._thread.join(timeout)
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


@dataclass
class Recording:
    """A recording read back: numeric columns as arrays, text columns as lists."""

    time_s: NDArray[np.float64]
    sp: NDArray[np.float64]
    pv: NDArray[np.float64]
    op: NDArray[np.float64]
    command: NDArray[np.float64]
    stem: NDArray[np.float64]
    quality: list[str]
    compensator: list[str] = field(default_factory=list)

    @property
    def error(self) -> NDArray[np.float64]:
        return self.sp - self.pv


def read_recording(path: Path | str) -> Recording:
    """Read a CSV recording (tolerates a truncated last line, as left by a killed process)."""
    rows: list[list[str]] = []
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        if tuple(header) != COLUMNS:
            raise ValueError(f"{path}: not a tankrig recording (header {header[:4]}...)")
        for row in reader:
            if len(row) == len(COLUMNS):
                rows.append(row)
    if not rows:
        raise ValueError(f"{path}: recording has no complete rows")
    col = {name: i for i, name in enumerate(COLUMNS)}

    def num(name: str) -> NDArray[np.float64]:
        return np.array([float(r[col[name]]) for r in rows])

    return Recording(
        num("time_s"),
        num("sp_cm"),
        num("pv_cm"),
        num("op_pct"),
        num("command_pct"),
        num("stem_pct"),
        [r[col["quality"]] for r in rows],
        [r[col["compensator"]] for r in rows],
    )
