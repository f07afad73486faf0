"""Read the columns of one loop file (CSV or Parquet) into float arrays, robustly.

What historian exports get wrong and what happens here: a binary file or one that is not UTF-8
(one clear :class:`LoopFileError`), a UTF-8 byte-order mark before the header (ignored), empty or
non-numeric cells and absurd values such as 1e300 (bad samples: NaN, counted in
:attr:`Table.notes`), more rows than ``max_rows`` (refused before memory grows, with the limit in
the message). CSV is read row by row with the standard library (no pyarrow import for a single
CSV); Parquet through pyarrow, only the columns asked for.
"""

from __future__ import annotations

import csv
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# |value| above this is not a measurement (a historian's overflow marker, 1e300, 9.9e37): bad sample
ABSURD = 1e12
DEFAULT_MAX_ROWS = 2_000_000
_SNIFF = 8192


class LoopFileError(ValueError):
    """A loop file cannot be used; the message is one line naming the file and the reason."""


@dataclass
class Table:
    """Numeric columns (NaN = bad sample), text columns and what was noticed while reading."""

    numeric: dict[str, Array]
    text: dict[str, list[str]] = field(default_factory=dict)
    n_rows: int = 0
    notes: list[str] = field(default_factory=list)


def _check_text(path: Path) -> None:
    try:
        with open(path, "rb") as fh:
            head = fh.read(_SNIFF)
    except OSError as exc:
        raise LoopFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not head.strip():
        raise LoopFileError(f"{path}: the file is empty")
    if b"\x00" in head:
        raise LoopFileError(f"{path}: not a text CSV file (binary content)")


def _to_float(cell: str) -> float:
    c = cell.strip()
    if not c:
        return np.nan
    try:
        v = float(c)
    except ValueError:
        return np.inf  # marks "not a number" for the counting below
    return v


def float_with_comma(cell: str) -> float:
    """``float(cell)``, also with a decimal comma (``12,5``: exports with ``;`` or tab between
    cells); ``ValueError`` for what is neither. The time base reads such a time column too."""
    try:
        return float(cell)
    except ValueError:
        if "," not in cell:
            raise
        return float(cell.replace(",", "."))


def _to_float_comma(cell: str) -> float:
    """:func:`_to_float` for a file with decimal commas."""
    v = _to_float(cell)
    if v == np.inf:
        try:
            return float_with_comma(cell.strip())
        except ValueError:
            return v
    return v


#: cell separators of CSV exports, tried in this order on the header line
DELIMITERS = (",", ";", "\t", "|")
#: lines before the header an export may carry (title, tag list, export time, units)
HEADER_SEARCH_LINES = 50


@dataclass(frozen=True)
class CsvLayout:
    """Where a CSV's header is and how its cells are split: found by :func:`csv_layout`."""

    skip: int  # lines before the header
    delimiter: str
    header: list[str]

    @property
    def decimal_comma(self) -> bool:
        return self.delimiter != ","


def csv_layout(path: Path, wanted: list[str]) -> CsvLayout:
    """The first of the first :data:`HEADER_SEARCH_LINES` lines that, split by one of
    :data:`DELIMITERS`, holds every ``wanted`` column name; else the first line split by
    commas (the read then says which columns are missing and which there are)."""
    first: CsvLayout | None = None
    with open(path, newline="", encoding="utf-8-sig") as fh:
        for k, line in enumerate(fh):
            if k >= HEADER_SEARCH_LINES:
                break
            for d in DELIMITERS:
                cells = [h.strip() for h in next(csv.reader([line], delimiter=d), [])]
                if first is None and d == ",":
                    first = CsvLayout(0, ",", cells)
                if wanted and all(w in cells for w in wanted):
                    return CsvLayout(k, d, cells)
    return first or CsvLayout(0, ",", [])


def read_csv(
    path: Path,
    numeric: dict[str, str],
    text: dict[str, str] | None = None,
    *,
    max_rows: int = DEFAULT_MAX_ROWS,
    progress: Callable[[int], None] | None = None,
) -> Table:
    """Read ``numeric`` (key -> column name) as floats and ``text`` columns as strings.

    Empty cells and non-numbers become NaN; the notes say how many of each."""
    text = text or {}
    _check_text(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # noqa: SIM115  (BOM tolerated)
    except OSError as exc:
        raise LoopFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    wanted = {**numeric, **text}
    try:
        layout = csv_layout(path, list(wanted.values()))
    except (UnicodeDecodeError, csv.Error):
        layout = CsvLayout(0, ",", [])  # the read below says what is wrong
    to_float = _to_float_comma if layout.decimal_comma else _to_float
    try:
        with fh:
            for _ in range(layout.skip):
                fh.readline()
            reader = csv.reader(fh, delimiter=layout.delimiter)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise LoopFileError(f"{path}: the file is empty") from None
            missing = [c for c in wanted.values() if c not in header]
            if missing:
                raise LoopFileError(
                    f"{path}: column(s) {', '.join(missing)} not found; "
                    f"columns are: {', '.join(header) or '(none)'}"
                )
            idx = {k: header.index(c) for k, c in numeric.items()}
            tidx = {k: header.index(c) for k, c in text.items()}
            cols = {k: array("d") for k in numeric}
            tcols: dict[str, list[str]] = {k: [] for k in text}
            n = 0
            short = 0
            width = len(header)
            for row in reader:
                if not row:
                    continue
                n += 1
                if n > max_rows:
                    raise LoopFileError(
                        f"{path}: more than {max_rows:,} rows (the limit; raise it with "
                        "--max-rows, or export a shorter window)"
                    )
                if len(row) < width:
                    short += 1
                    row = row + [""] * (width - len(row))
                for k, i in idx.items():
                    cols[k].append(to_float(row[i]))
                for k, i in tidx.items():
                    tcols[k].append(row[i].strip())
                if progress is not None and n % 100_000 == 0:
                    progress(n)
    except UnicodeDecodeError as exc:
        raise LoopFileError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except csv.Error as exc:
        raise LoopFileError(f"{path}: not a readable CSV ({exc})") from None
    out = Table({k: np.frombuffer(v, dtype=np.float64).copy() for k, v in cols.items()}, tcols, n)
    if layout.skip or layout.delimiter != ",":
        sep = {"\t": "tab"}.get(layout.delimiter, repr(layout.delimiter))
        out.notes.append(
            f"header on line {layout.skip + 1}, cells split by {sep}"
            + (", decimal commas read" if layout.decimal_comma else "")
        )
    if short:
        out.notes.append(f"{short} rows shorter than the header (missing cells are gaps)")
    _sanitise(out, path)
    return out


def read_parquet(
    path: Path, numeric: dict[str, str], text: dict[str, str] | None = None, *,
    max_rows: int = DEFAULT_MAX_ROWS,
) -> Table:  # fmt: skip
    """The same from a Parquet file (pyarrow). Timestamp columns become epoch seconds."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    text = text or {}
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise LoopFileError(f"{path}: not a readable Parquet file ({exc})") from None
    names = pf.schema_arrow.names
    wanted = {**numeric, **text}
    missing = [c for c in wanted.values() if c not in names]
    if missing:
        raise LoopFileError(
            f"{path}: column(s) {', '.join(missing)} not found; columns are: {', '.join(names)}"
        )
    n = pf.metadata.num_rows
    if n > max_rows:
        raise LoopFileError(
            f"{path}: {n:,} rows, more than the limit of {max_rows:,} (raise it with --max-rows)"
        )
    try:
        tab = pf.read(columns=sorted(set(wanted.values())))
    except (OSError, pa.ArrowException) as exc:
        raise LoopFileError(f"{path}: cannot read ({exc})") from None
    out = Table({}, {}, n)
    for k, c in numeric.items():
        col = tab.column(c)
        if pa.types.is_timestamp(col.type):
            col = pc.divide(pc.cast(pc.cast(col, pa.timestamp("ns")), pa.int64()), 1e9)
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out.text[k] = [("" if v is None else str(v)) for v in col.to_pylist()]
            out.numeric[k] = np.full(n, np.nan)
            continue
        try:
            out.numeric[k] = np.asarray(
                col.cast(pa.float64()).to_numpy(zero_copy_only=False), dtype=np.float64
            ).copy()
        except pa.ArrowException:
            raise LoopFileError(f"{path}: column {c} is not numeric ({col.type})") from None
    for k, c in text.items():
        out.text[k] = [("" if v is None else str(v)) for v in tab.column(c).to_pylist()]
    _sanitise(out, path)
    return out


def _sanitise(t: Table, path: Path) -> None:
    """NaN for empty cells, non-numbers and absurd values; say how many of each."""
    empty = bad = absurd = 0
    for k, a in t.numeric.items():
        if k in t.text:  # a text time column, parsed later
            continue
        nan = np.isnan(a)
        notnum = np.isinf(a)
        with np.errstate(invalid="ignore", over="ignore"):
            big = np.isfinite(a) & (np.abs(a) > ABSURD)
        empty += int(nan.sum())
        bad += int(notnum.sum())
        absurd += int(big.sum())
        a[notnum | big] = np.nan
    if empty:
        t.notes.append(f"{empty} empty cells (gaps)")
    if bad:
        t.notes.append(f"{bad} cells not a number (treated as bad samples)")
    if absurd:
        t.notes.append(f"{absurd} values beyond +-{ABSURD:g} (treated as bad samples)")


def read_header(path: Path, wanted: list[str]) -> list[str]:
    """The column names of a loop file (a CSV's header line as :func:`csv_layout` finds it by
    the ``wanted`` names, a Parquet file's schema), to look for a column no option named (the
    mode); ``[]`` when they cannot be read (the read of the columns asked for says why)."""
    if path.suffix.lower() in (".parquet", ".pq"):
        try:
            import pyarrow.parquet as pq

            return list(pq.ParquetFile(path).schema_arrow.names)
        except Exception:  # read_parquet reports it, with its reason
            return []
    try:
        return csv_layout(path, wanted).header
    except (OSError, UnicodeDecodeError, csv.Error):
        return []


def read_table(
    path: Path,
    numeric: dict[str, str],
    text: dict[str, str] | None = None,
    *,
    max_rows: int = DEFAULT_MAX_ROWS,
    progress: Callable[[int], None] | None = None,
) -> Table:
    """CSV or Parquet by the file name (``.parquet``/``.pq``), else CSV."""
    if path.suffix.lower() in (".parquet", ".pq"):
        return read_parquet(path, numeric, text, max_rows=max_rows)
    return read_csv(path, numeric, text, max_rows=max_rows, progress=progress)
