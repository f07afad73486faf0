"""Time stamps to a uniform sample grid: ISO text or epoch numbers, irregular sampling resampled.

Historians export seconds (epoch or relative), ISO 8601 text or a layout of their own
(:data:`LAYOUTS`); compression and missed
polls make the spacing irregular. The diagnosis needs equally spaced samples with NaN for gaps, so
the loop is put on a grid of the median sample time: when the spacing varies by more than
``IRREGULAR_TOL`` of it the values are linearly interpolated onto the grid (and that is reported),
and a grid point further than 1.5 sample times from any recorded sample is a gap (NaN).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .tables import float_with_comma

Array = NDArray[np.float64]
IRREGULAR_TOL = 0.1


class TimebaseError(ValueError):
    pass


#: date-time layouts of historian and DCS exports beyond ISO 8601, tried in this order on the
#: column's first and last stamps (day-first and month-first both listed: the pair is told
#: apart by the stamps, see :func:`_layout`); a time of day alone rolls over at midnight
LAYOUTS = (
    "%Y/%m/%d %H:%M:%S.%f", "%Y/%m/%d %H:%M:%S", "%Y/%m/%d %H:%M",
    "%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S",  # ISO's order without its zero padding
    "%d/%m/%Y %H:%M:%S.%f", "%d/%m/%Y %H:%M:%S", "%d/%m/%Y %H:%M",
    "%m/%d/%Y %H:%M:%S.%f", "%m/%d/%Y %H:%M:%S", "%m/%d/%Y %H:%M",
    "%m/%d/%Y %I:%M:%S %p", "%m/%d/%Y %I:%M %p", "%d/%m/%Y %I:%M:%S %p",
    "%d.%m.%Y %H:%M:%S", "%d.%m.%Y %H:%M", "%d-%m-%Y %H:%M:%S",
    "%d-%b-%Y %H:%M:%S", "%d-%b-%y %H:%M:%S", "%d-%b-%Y %H:%M:%S.%f", "%d-%b-%y %H:%M:%S.%f",
    "%Y%m%d %H:%M:%S", "%Y%m%d%H%M%S",
    "%H:%M:%S.%f", "%H:%M:%S",
)  # fmt: skip
_TIME_OF_DAY = ("%H:%M:%S.%f", "%H:%M:%S")
_SAMPLE = 64  # stamps from each end of the column that choose the layout


def _iso(c: str) -> float:
    ts = _dt.datetime.fromisoformat(c.replace("Z", "+00:00").replace("z", "+00:00"))
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=_dt.UTC)
    return ts.timestamp()


def _trim_fraction(c: str) -> str:
    """At most 6 decimals of seconds (historians write nanoseconds; strptime takes micro)."""
    head, dot, frac = c.rpartition(".")
    if dot and frac.isdigit() and len(frac) > 6 and ":" in head:
        return f"{head}.{frac[:6]}"
    return c


def _strp(c: str, layout: str) -> float:
    ts = _dt.datetime.strptime(_trim_fraction(c), layout)
    if layout in _TIME_OF_DAY:
        return ts.hour * 3600.0 + ts.minute * 60.0 + ts.second + ts.microsecond * 1e-6
    return ts.replace(tzinfo=_dt.UTC).timestamp()


def _layout(sample: list[str]) -> str | None:
    """The first layout of :data:`LAYOUTS` that reads every sampled stamp and puts them in
    increasing order; of day-first and month-first both doing so, the one with the smaller
    largest step (a wrong order jumps by a month where the day changes)."""
    best: tuple[float, str] | None = None
    for layout in LAYOUTS:
        try:
            v = np.array([_strp(c, layout) for c in sample])
        except ValueError:
            continue
        steps = np.diff(v)
        if layout in _TIME_OF_DAY:
            steps = np.where(steps < -43_200.0, steps + 86_400.0, steps)
        if steps.size and np.any(steps < 0):
            continue
        span = float(steps.max()) if steps.size else 0.0
        if best is None or span < best[0]:
            best = (span, layout)
        if "%d/%m" not in layout and "%m/%d" not in layout:
            break  # an unambiguous layout: no need to look further
    return None if best is None else best[1]


def _fill(
    out: Array, cells: Sequence[str], filled: list[int], read: Callable[[str], float]
) -> Array:
    """``out[i] = read(cells[i])`` for the filled cells; a cell that does not read stays NaN."""
    for i in filled:
        with contextlib.suppress(ValueError):
            out[i] = read(cells[i])
    return out


def parse_times(cells: Sequence[str]) -> Array:
    """Seconds from numbers, ISO 8601 text (naive = UTC) or one of the export layouts of
    :data:`LAYOUTS` (``2024/03/05 10:00:10``, ``05.03.2024 10:00:10``, ``3/5/2024 10:00:10 AM``,
    ``05-Mar-24 10:00:10``, a time of day alone, ...); NaN where the cell does not parse."""
    out = np.full(len(cells), np.nan)
    filled = [i for i, c in enumerate(cells) if c]
    if not filled:
        return out
    first = cells[filled[0]]
    for read in (float_with_comma, _iso):  # the first cell says which: numbers, else ISO text
        try:
            read(first)
        except ValueError:
            continue
        return _fill(out, cells, filled, read)
    ends = filled[:_SAMPLE] + filled[-_SAMPLE:] if len(filled) > 2 * _SAMPLE else filled
    readable = [cells[i] for i in ends]
    layout = _layout(readable)
    if layout is None:
        return out
    _fill(out, cells, filled, lambda c: _strp(c, layout))
    if layout in _TIME_OF_DAY:  # past midnight: a day later
        ok = np.flatnonzero(np.isfinite(out))
        back = np.diff(out[ok]) < -43_200.0
        out[ok[1:]] += 86_400.0 * np.cumsum(back)
    return out


#: numeric time stamps beyond this are not epoch seconds (the year 5138) but milliseconds,
#: microseconds or nanoseconds since 1970, as historians' APIs export them
EPOCH_SECONDS_MAX = 1e11


def seconds_of_epoch_units(t: Array) -> tuple[Array, str | None]:
    """Numeric stamps in s; epoch ms, us or ns (every finite stamp beyond
    :data:`EPOCH_SECONDS_MAX`, by powers of 1000) divided down, with a note saying so."""
    ok = t[np.isfinite(t)]
    if not ok.size or ok.min() <= EPOCH_SECONDS_MAX:
        return t, None
    for unit, scale in (("ms", 1e3), ("us", 1e6), ("ns", 1e9)):
        if ok.min() / scale <= EPOCH_SECONDS_MAX:
            return t / scale, f"time stamps read as epoch {unit}"
    return t, None


@dataclass
class Grid:
    dt: float
    t: Array  # grid times, s from the first sample
    columns: dict[str, Array]
    masks: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)


def _rows(
    keep: NDArray[np.bool_],
    t: Array,
    columns: dict[str, Array],
    masks: dict[str, NDArray[np.bool_]],
) -> tuple[Array, dict[str, Array], dict[str, NDArray[np.bool_]]]:
    """The time stamps, columns and masks of the rows ``keep`` selects."""
    return t[keep], {k: v[keep] for k, v in columns.items()}, {k: v[keep] for k, v in masks.items()}


def to_grid(
    t: Array | None,
    columns: dict[str, Array],
    masks: dict[str, NDArray[np.bool_]] | None = None,
    dt: float | None = None,
) -> Grid:
    """Put ``columns`` (NaN = bad) on a uniform grid; ``masks`` (bool) by nearest sample.

    With ``dt`` and no ``t`` the rows are taken as equally spaced at ``dt``."""
    masks = masks or {}
    notes: list[str] = []
    flags: list[str] = []
    n = next(iter(columns.values())).size
    if t is None:
        if dt is None or not np.isfinite(dt) or dt <= 0:
            raise TimebaseError("no time column and no sample time given")
        return Grid(
            float(dt), np.arange(n, dtype=np.float64) * float(dt), columns, masks, notes, flags
        )
    good = np.isfinite(t)
    if good.sum() < 2:
        raise TimebaseError("the time column has fewer than 2 readable time stamps")
    if not good.all():
        notes.append(f"{int((~good).sum())} rows without a readable time stamp dropped")
        t, columns, masks = _rows(good, t, columns, masks)
    steps = np.diff(t)
    if np.any(steps < 0):
        k = int(np.flatnonzero(steps < 0)[0])
        raise TimebaseError(
            f"time column must increase strictly (sample {k + 2} after {k + 1}); or give --dt"
        )
    if np.any(steps == 0):  # a row exported twice: the first kept
        keep = np.concatenate([[True], steps > 0])
        notes.append(f"{int((~keep).sum())} rows with the time stamp of the row before dropped")
        t, columns, masks = _rows(keep, t, columns, masks)
        steps = np.diff(t)
    step = float(np.median(steps)) if dt is None else float(dt)
    if not np.isfinite(step) or step <= 0:
        raise TimebaseError(f"sample time must be > 0 s, got {step}")
    t0 = float(t[0])
    rel = t - t0
    spread = float(np.max(np.abs(steps - step))) / step
    if spread <= IRREGULAR_TOL and dt is None:
        return Grid(step, rel, columns, masks, notes, flags)
    grid = np.arange(0.0, rel[-1] + 0.5 * step, step)
    # nearest recorded sample of every grid point, to find gaps and carry masks
    j = np.clip(np.searchsorted(rel, grid), 1, rel.size - 1)
    near = np.where(np.abs(rel[j - 1] - grid) <= np.abs(rel[j] - grid), j - 1, j)
    gap = np.abs(rel[near] - grid) > 1.5 * step
    out: dict[str, Array] = {}
    for name, v in columns.items():
        ok = np.isfinite(v)
        if ok.sum() < 2:
            out[name] = np.full(grid.size, np.nan)
            continue
        g = np.interp(grid, rel[ok], v[ok])
        g[gap | ~ok[near]] = np.nan
        out[name] = g
    gm = {name: v[near] for name, v in masks.items()}
    notes.append(
        f"sample time varies ({steps.min():g}..{steps.max():g} s): resampled onto a uniform "
        f"{step:g} s grid ({grid.size} samples, {int(gap.sum())} grid points in gaps)"
    )
    flags.append("resampled")
    return Grid(step, grid, out, gm, notes, flags)
