"""The table's figures drawn in a second process while the first computes (issue 26).

``sim-rig study --table`` spends about as long drawing its 13 grids (importing matplotlib,
drawing two backgrounds, 13 foregrounds, writing PNGs) as it spends on the runs. On a machine
with two cores the drawing can overlap the runs: :class:`GridPainter` forks a child at the
start of the table, the child imports matplotlib and lays out its :class:`~sim_rig.plots.
GridFigure` while the parent loads its kernels, and draws each grid as soon as the parent hands
it over (the moves family first, then Table 7.9's grids while the bound-rule ensemble runs).

Only the window a grid shows crosses the pipe (:class:`~sim_rig.plots.PanelWindow`: the last
``last_s`` of SP, PV and stem, a few MB for the whole table instead of ten times that). The
pictures are those of the in-process :class:`GridFigure` (a test compares the pixels).

Nothing is lost when the child cannot be had or fails: :meth:`GridPainter.finish` then draws
every grid in this process. Without the ``fork`` start method (not on Linux) the painter draws
in this process from the start.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from .loop import Traces
from .plots import GridFigure, PanelWindow

Runs = list[tuple[str, Traces]]
#: the longest wait for the child's answer once every job is sent (13 grids take ~2 s)
ANSWER_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class GridJob:
    """One grid: its panels' windows, the file, the title, the switch line."""

    windows: list[PanelWindow]
    path: Path
    title: str
    switch_s: float | None


def _draw_all(panels: int, jobs: list[GridJob]) -> list[Path]:
    grid = GridFigure(panels)
    try:
        return [grid.draw_windows(j.windows, j.path, j.title, j.switch_s) for j in jobs]
    finally:
        grid.close()


def _serve(conn: Connection, panels: int) -> None:
    """The child: lay out the figure, then draw each job received until ``None``; answer with
    the files written, or with ``("error", text)``. A parent that goes away ends it quietly."""
    try:
        grid = GridFigure(panels)
        done: list[Path] = []
        while (job := conn.recv()) is not None:
            done.append(grid.draw_windows(job.windows, job.path, job.title, job.switch_s))
        grid.close()
        answer: tuple[str, Any] = ("ok", done)
    except EOFError:  # the parent closed the pipe: nothing more to do
        return
    except BaseException:  # every other failure goes back to the parent
        answer = ("error", traceback.format_exc())
    try:
        conn.send(answer)
    except OSError:
        pass
    finally:
        conn.close()


@dataclass
class GridPainter:
    """Grids of up to ``panels`` panels, drawn in a forked child (or here, see the module).

    The jobs go to the child through a thread of this process, so that :meth:`draw` returns
    at once: a pipe holds 64 KB, a grid's windows up to a few MB, and the child reads a job
    only when it has drawn the one before."""

    panels: int
    parallel: bool = True
    jobs: list[GridJob] = field(default_factory=list)
    failure: str | None = None
    _conn: Connection | None = field(default=None, repr=False)
    _proc: Any = field(default=None, repr=False)
    _outbox: queue.SimpleQueue[GridJob | None] = field(
        default_factory=queue.SimpleQueue, repr=False
    )
    _sender: threading.Thread | None = field(default=None, repr=False)
    _answered: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if not self.parallel or "fork" not in mp.get_all_start_methods() or self.panels < 1:
            return
        ctx = mp.get_context("fork")
        try:
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_serve, args=(child, self.panels), daemon=True)
            self._proc.start()
            child.close()
        except OSError as exc:  # no process to be had: draw here
            self.failure, self._conn, self._proc = f"no drawing process: {exc}", None, None
            return
        self._sender = threading.Thread(target=self._send_all, name="grid-painter", daemon=True)
        self._sender.start()

    def _send_all(self) -> None:
        """The sender thread: every queued job, then the ``None`` that asks for the answer."""
        assert self._conn is not None
        while True:
            job = self._outbox.get()
            try:
                self._conn.send(job)
            except (OSError, ValueError) as exc:
                self.failure = self.failure or f"the drawing process went away: {exc}"
                return
            if job is None:
                return

    def draw(
        self,
        runs: Runs,
        path: Path,
        title: str,
        switch_s: float | None = None,
        last_s: float = 600.0,
    ) -> None:
        """Queue one grid (drawn now in the child, or at :meth:`finish`)."""
        if len(runs) > self.panels:
            raise ValueError(f"{len(runs)} runs for a grid of {self.panels} panels")
        windows = [PanelWindow.of(n, t, last_s) for n, t in runs]
        job = GridJob(windows, Path(path), title, switch_s)
        self.jobs.append(job)
        if self._sender is not None:
            self._outbox.put(job)

    def finish(self) -> list[Path]:
        """Every queued grid's file, in the order queued; drawn here if the child failed."""
        if self._sender is not None and self._conn is not None:
            self._outbox.put(None)
            self._sender.join()
            # the child's answer, even after a failed send: an error it sent before it closed
            # its end is still in the pipe
            status: str = "error"
            value: Any = self.failure
            try:
                if self._conn.poll(ANSWER_TIMEOUT_S):
                    status, value = self._conn.recv()
                else:
                    value = f"no answer from the drawing process in {ANSWER_TIMEOUT_S:.0f} s"
            except (EOFError, OSError) as exc:
                value = self.failure or f"the drawing process went away: {exc!r}"
            self._answered = status == "ok"
            if self._answered:
                self.close()
                return list(value)
            self.failure = str(value)
        self.close()
        return _draw_all(self.panels, self.jobs) if self.jobs else []

    def close(self) -> None:
        """End the child and the sender (if any); safe to call more than once."""
        if self._proc is not None and self._proc.is_alive() and not self._answered:
            self._proc.terminate()  # unfinished (a failure here or there): not needed
        if self._sender is not None:  # a send to the ended child fails; a waiting get ends
            self._outbox.put(None)
            self._sender.join(timeout=5.0)
            self._sender = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
            self._proc = None
