"""Which loops to screen: a file, a folder, a glob, a long table or a manifest -> :class:`LoopSpec`.

A :class:`LoopSpec` is small and picklable (a path and column names, or for a long table the
loop's rows already split out), so it can be shipped to a worker process or a Dask worker, which
loads the data itself with :func:`load_loop`. Nothing here reads more than one loop at a time,
except a long table (``loop, time, sp, pv, op[, mode]`` in one file), which is read once and split.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import json
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .modes import DEFAULT_AUTO_VALUES, MANUAL_VALUES
from .tables import DEFAULT_MAX_ROWS, LoopFileError, Table, read_header, read_table
from .timebase import TimebaseError, parse_times, seconds_of_epoch_units, to_grid

Array = NDArray[np.float64]
LoopType = Literal["flow", "level", "pressure", "temperature", "analyser", "auto"]
LOOP_FILE_SUFFIXES = (".csv", ".parquet", ".pq")
#: a mode column found by its name is used when at least this share of its non-empty cells are
#: known values (automatic or manual): a column of codes we cannot read masks nothing
KNOWN_MODE_SHARE = 0.95


class SourceError(ValueError):
    """The screening inputs themselves are unusable (no files, a bad manifest)."""


@dataclass(frozen=True)
class Columns:
    time: str | None = "time_s"
    sp: str = "sp_cm"
    pv: str = "pv_cm"
    op: str = "command_pct"  # the runtime's valve command (docs/diagnosis.md)
    mode: str | None = None


@dataclass(frozen=True)
class LoopSpec:
    loop_id: str
    path: str
    columns: Columns = field(default_factory=Columns)
    dt: float | None = None
    loop_type: str = "auto"
    units: str | None = None
    auto_values: tuple[str, ...] = DEFAULT_AUTO_VALUES
    max_rows: int = DEFAULT_MAX_ROWS
    last_s: float | None = None
    # a long table's loop: its rows, already split out (time, sp, pv, op[, mode] as lists)
    rows: dict[str, Any] | None = None
    # with no mode column named: look for one by its name (find_mode_column)
    find_mode: bool = True
    error: str | None = None  # known bad before loading (e.g. an unreadable long table)

    def fingerprint(self, settings: dict[str, Any]) -> str:
        """Loop identity for resuming: file size and mtime, columns, settings."""
        try:
            st = Path(self.path).stat()
            stamp: list[int | None] = [st.st_size, st.st_mtime_ns]
        except OSError:
            stamp = [None, None]
        key = {
            "file": stamp,
            "columns": self.columns.__dict__,
            "dt": self.dt,
            "loop_type": self.loop_type,
            "auto_values": list(self.auto_values),
            "last_s": self.last_s,
            "settings": settings,
        }
        blob = json.dumps(key, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class LoopData:
    loop_id: str
    dt: float
    t: Array
    sp: Array
    pv: Array
    op: Array
    auto: NDArray[np.bool_] | None
    loop_type: str
    notes: list[str]
    flags: list[str]
    # the loop's ISA tag for its type (auto): from the loop id's words, else the columns' names;
    # else a type word of the loop id or the PV column (``tank3_level``)
    tag: str | None = None


def _mode_mask(cells: list[str], auto_values: tuple[str, ...]) -> NDArray[np.bool_]:
    auto = {a.strip().lower() for a in auto_values}
    return np.fromiter((c.strip().lower() in auto for c in cells), dtype=bool, count=len(cells))


def _words(name: str) -> list[str]:
    return [w for w in re.split(r"[.\s_:/\-]+", name.strip().lower()) if w]


def find_mode_column(header: list[str], pv: str) -> tuple[str | None, str | None]:
    """A mode column by its name, and a note when there is one or more.

    A name whose last word is ``mode`` (``MODE``, ``21FIC1034.MODE``, ``fic101_mode``) or
    ends in ``mode actual`` (DeltaV's ``MODE.ACTUAL``). Of several, the one whose other words
    are the PV column's (``21FIC1034.MODE`` beside ``21FIC1034.PV``); if that does not decide,
    none (the note says to give ``--mode``)."""

    def is_mode(name: str) -> bool:
        w = _words(name)
        return bool(w) and (w[-1] == "mode" or w[-2:] == ["mode", "actual"])

    found = [h for h in header if is_mode(h) and h != pv]
    if not found:
        return None, None
    if len(found) > 1:
        stem = _words(pv)[:-1]
        same = [h for h in found if [w for w in _words(h) if w not in ("mode", "actual")] == stem]
        if len(same) != 1:
            names = ", ".join(found)
            return None, f"several mode columns ({names}); none used: give --mode"
        found = same
    return found[0], f"mode column {found[0]} (found by its name)"


def _readable_mode(cells: list[str], auto_values: tuple[str, ...], column: str) -> str | None:
    """None when a found mode column can be read, else the note why it is not used."""
    known = {a.strip().lower() for a in auto_values} | set(MANUAL_VALUES)
    values = [c.strip().lower() for c in cells if c.strip()]
    if not values:
        return f"mode column {column} is empty; not used"
    share = sum(v in known for v in values) / len(values)
    if share >= KNOWN_MODE_SHARE:
        return None
    odd = sorted({v for v in values if v not in known})
    shown = ", ".join(odd[:5]) + (", ..." if len(odd) > 5 else "")
    return (
        f"mode column {column}: values not understood ({shown}); not used (give --mode "
        "and --auto-values to use it)"
    )


#: an OP whose every sample lies in [0, 1] and that spans more than this is a fraction of 1
#: (historians that store the output so): read as % (x 100). A real OP in % that stays inside
#: 0-1 % all the time, with a swing of over 0.05 %, is a valve closed in saturation; the
#: quality step would not judge it either.
OP_FRACTION_SPAN = 0.05


def op_in_percent(op: Array) -> tuple[Array, str | None]:
    """The OP in %, and a note when it was a fraction of 1 (see :data:`OP_FRACTION_SPAN`)."""
    ok = op[np.isfinite(op)]
    if ok.size and ok.min() >= 0.0 and ok.max() <= 1.0 and np.ptp(ok) > OP_FRACTION_SPAN:
        return op * 100.0, "OP read as a fraction of 1 (every sample in 0..1): x 100 for %"
    return op, None


def load_loop(spec: LoopSpec, progress: Callable[[int], None] | None = None) -> LoopData:
    """Read, clean and grid one loop; raises :class:`LoopFileError` with a one-line reason."""
    if spec.error:
        raise LoopFileError(spec.error)
    c = spec.columns
    tcol = None if spec.dt is not None else c.time
    if spec.rows is not None:
        tab = Table(
            {k: np.asarray(spec.rows[k], dtype=np.float64) for k in ("sp", "pv", "op")},
            {k: spec.rows[k] for k in ("time", "mode") if spec.rows.get(k) is not None},
            len(spec.rows["pv"]),
        )
        if tcol is None:
            tab.text.pop("time", None)
    else:
        numeric = {"sp": c.sp, "pv": c.pv, "op": c.op}
        text: dict[str, str] = {}
        if tcol is not None:
            text["time"] = tcol
        mode_col, mode_note = c.mode, None
        if mode_col is None and spec.find_mode:
            header = read_header(Path(spec.path), [*numeric.values(), *text.values()])
            mode_col, mode_note = find_mode_column(header, c.pv)
        if mode_col is not None:
            text["mode"] = mode_col
        tab = read_table(Path(spec.path), numeric, text, max_rows=spec.max_rows, progress=progress)
        if c.mode is None and "mode" in tab.text:  # found, not named: used only if readable
            why = _readable_mode(tab.text["mode"], spec.auto_values, str(mode_col))
            if why is not None:
                mode_note = why
                del tab.text["mode"]
        if mode_note is not None:
            tab.notes.append(mode_note)
    if tab.n_rows == 0:
        raise LoopFileError(f"{spec.path}: no data rows")
    notes = list(tab.notes)
    t = None
    if tcol is not None:
        t = (
            tab.numeric["time"]
            if "time" in tab.numeric and "time" not in tab.text
            else parse_times(tab.text["time"])
        )
        t, unit_note = seconds_of_epoch_units(t)
        if unit_note:
            notes.append(unit_note)
    masks = {}
    if "mode" in tab.text:
        masks["auto"] = _mode_mask(tab.text["mode"], spec.auto_values)
    cols = {k: tab.numeric[k] for k in ("sp", "pv", "op")}
    try:
        g = to_grid(t, cols, masks, spec.dt)
    except TimebaseError as exc:
        raise LoopFileError(f"{spec.path}: {exc}") from None
    notes += g.notes
    sp, pv, op = g.columns["sp"], g.columns["pv"], g.columns["op"]
    auto = g.masks.get("auto")
    tt = g.t
    if spec.last_s is not None:
        k = max(0, pv.size - round(spec.last_s / g.dt))
        tt, sp, pv, op = tt[k:], sp[k:], pv[k:], op[k:]
        auto = None if auto is None else auto[k:]
    if not np.isfinite(pv).any() or not np.isfinite(op).any():
        raise LoopFileError(f"{spec.path}: no usable PV or OP samples")
    op, fraction_note = op_in_percent(op)
    if fraction_note:
        notes.append(fraction_note)
    flags = list(g.flags)
    if auto is not None and not auto.any():
        seen = sorted({v.strip() for v in tab.text.get("mode", []) if v.strip()})[:5]
        notes.append(
            "the loop is never in automatic mode"
            + (
                f" (mode values: {', '.join(seen)}; automatic: {', '.join(spec.auto_values)})"
                if seen
                else ""
            )
        )
        flags.append("manual")
    from plc_runtime.diagnosis.looptype import find_tag, find_type_word

    tag = find_tag(spec.loop_id, c.pv, c.sp, c.op) or find_type_word(spec.loop_id, c.pv)
    return LoopData(spec.loop_id, g.dt, tt, sp, pv, op, auto, spec.loop_type, notes, flags, tag)


# ------------------------------------------------------------------------ discovery


def _loop_id(path: Path, root: Path | None) -> str:
    if root is not None:
        try:
            return str(path.relative_to(root).with_suffix(""))
        except ValueError:
            pass
    return path.stem


def expand_recording(pattern: str) -> tuple[list[Path], Path | None]:
    """Files of a folder (its loop files, sorted), a glob, or one file; and their root."""
    p = Path(pattern)
    if p.is_dir():
        files = sorted(
            f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in LOOP_FILE_SUFFIXES
        )
        if not files:
            raise SourceError(f"{p}: no .csv or .parquet files in this folder")
        return files, p
    if any(ch in pattern for ch in "*?["):
        files = sorted(Path(f) for f in glob.glob(pattern, recursive=True) if Path(f).is_file())
        if not files:
            raise SourceError(f"no files match {pattern!r}")
        return files, None
    if not p.exists():
        raise SourceError(f"{p}: no such file or folder")
    return [p], None


def specs_from_files(files: list[Path], root: Path | None, template: LoopSpec) -> list[LoopSpec]:
    seen: dict[str, int] = {}
    out = []
    for f in files:
        lid = _loop_id(f, root)
        if lid in seen:  # a.csv and a.parquet: keep both, apart
            lid = f"{lid}{f.suffix}"
        seen[lid] = 1
        out.append(replace(template, loop_id=lid, path=str(f)))
    return out


def specs_from_long_table(path: Path, loop_column: str, template: LoopSpec) -> list[LoopSpec]:
    """Split a long table (one row per loop and sample) into one spec per loop."""
    c = template.columns
    numeric = {"sp": c.sp, "pv": c.pv, "op": c.op}
    text = {"loop": loop_column}
    if c.time is not None and template.dt is None:
        text["time"] = c.time
    if c.mode is not None:
        text["mode"] = c.mode
    try:
        tab = read_table(path, numeric, text, max_rows=template.max_rows)
    except LoopFileError as exc:
        raise SourceError(str(exc)) from None
    loops = np.asarray(tab.text["loop"], dtype=object)
    order: dict[str, list[int]] = {}
    for i, name in enumerate(loops):
        order.setdefault(str(name) or "(no loop id)", []).append(i)
    out = []
    for name, rows in order.items():
        idx = np.asarray(rows)
        d: dict[str, Any] = {k: tab.numeric[k][idx].tolist() for k in ("sp", "pv", "op")}
        for k in ("time", "mode"):
            d[k] = [tab.text[k][i] for i in rows] if k in tab.text else None
        out.append(replace(template, loop_id=name, path=str(path), rows=d))
    return out


# ------------------------------------------------------------------------ manifest


class ManifestLoop(BaseModel):
    model_config = ConfigDict(extra="forbid")

    loop: str = Field(..., min_length=1, max_length=200)
    file: str = Field(..., min_length=1)
    time: str | None = None
    sp: str | None = None
    pv: str | None = None
    op: str | None = None
    mode: str | None = None
    dt: float | None = Field(None, gt=0.0, le=86400.0)
    loop_type: LoopType = "auto"
    units: str | None = None
    auto_values: list[str] | None = None

    @field_validator("auto_values", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        if isinstance(v, str):
            return [x.strip() for x in v.split(",") if x.strip()] or None
        return v

    @field_validator("time", "sp", "pv", "op", "mode", "units", mode="before")
    @classmethod
    def _empty_none(cls, v: Any) -> Any:
        return None if isinstance(v, str) and not v.strip() else v


def read_manifest(path: Path, template: LoopSpec) -> list[LoopSpec]:
    """A TOML (``[[loop]]`` tables) or CSV manifest; files relative to the manifest."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SourceError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        if path.suffix.lower() == ".toml":
            doc = tomllib.loads(raw.decode("utf-8-sig"))
            entries = doc.get("loop")
            if not isinstance(entries, list) or not entries:
                raise SourceError(f"{path}: no [[loop]] tables")
        else:
            rows = csv.DictReader(raw.decode("utf-8-sig").splitlines())
            entries = [{k: v for k, v in r.items() if k and v not in (None, "")} for r in rows]
            if not entries:
                raise SourceError(f"{path}: no loops listed")
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError, csv.Error) as exc:
        msg = "too deeply nested" if isinstance(exc, RecursionError) else str(exc).splitlines()[0]
        raise SourceError(f"{path}: not a readable manifest ({msg})") from None
    out = []
    base = path.parent
    seen: set[str] = set()
    for i, e in enumerate(entries, start=1):
        try:
            m = ManifestLoop.model_validate(e)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"])
            raise SourceError(f"{path}: loop {i}: {where}: {first['msg']}") from None
        if m.loop in seen:
            raise SourceError(f"{path}: loop id {m.loop!r} listed twice")
        seen.add(m.loop)
        tc = template.columns
        cols = Columns(
            time=m.time or tc.time,
            sp=m.sp or tc.sp,
            pv=m.pv or tc.pv,
            op=m.op or tc.op,
            mode=m.mode or tc.mode,
        )
        f = Path(m.file)
        out.append(
            replace(
                template,
                loop_id=m.loop,
                path=str(f if f.is_absolute() else base / f),
                columns=cols,
                dt=m.dt if m.dt is not None else template.dt,
                loop_type=m.loop_type if m.loop_type != "auto" else template.loop_type,
                units=m.units,
                auto_values=tuple(m.auto_values) if m.auto_values else template.auto_values,
            )
        )
    return out
