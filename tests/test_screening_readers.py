"""Screening inputs (issue 24, #28's file items): CSV/Parquet loop files, ISO/epoch time stamps,
irregular sampling, long tables, manifests, and the bad files historians produce."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import numpy as np
import pytest

from plc_runtime.screening.sources import (
    Columns,
    LoopSpec,
    SourceError,
    expand_recording,
    load_loop,
    read_manifest,
    specs_from_files,
    specs_from_long_table,
)
from plc_runtime.screening.tables import LoopFileError, read_table
from plc_runtime.screening.timebase import parse_times, to_grid

COLS = Columns(time="time", sp="sp", pv="pv", op="op", mode="mode")


def _write(path: Path, rows: list[list[object]], header: str = "time,sp,pv,op,mode") -> Path:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(header + "\n")
        csv.writer(fh).writerows(rows)
    return path


def _loop_rows(n: int = 200, dt_s: float = 10.0) -> list[list[object]]:
    rng = np.random.default_rng(3)
    return [
        [f"{k * dt_s:.1f}", "50", f"{50 + rng.normal():.3f}", f"{40 + rng.normal():.3f}", "AUTO"]
        for k in range(n)
    ]


def _spec(path: Path, **kw: object) -> LoopSpec:
    return LoopSpec(loop_id=path.stem, path=str(path), columns=COLS, **kw)  # type: ignore[arg-type]


def test_csv_with_bom_empty_cells_and_absurd_values(tmp_path: Path) -> None:
    rows = _loop_rows()
    rows[5][2] = ""  # empty PV cell
    rows[6][3] = "1e300"  # a historian's overflow marker
    rows[7][2] = "#BAD"  # not a number
    p = tmp_path / "x.csv"
    with open(p, "w", newline="", encoding="utf-8-sig") as fh:  # BOM before the header
        fh.write("time,sp,pv,op,mode\n")
        csv.writer(fh).writerows(rows)
    with np.errstate(all="raise"):  # no overflow or invalid-value warnings on the way
        d = load_loop(_spec(p, auto_values=("AUTO",)))
    assert d.dt == 10.0 and d.pv.size == 200
    assert np.isnan(d.pv[5]) and np.isnan(d.op[6]) and np.isnan(d.pv[7])
    assert np.isfinite(np.delete(d.pv, [5, 7])).all()
    text = " ".join(d.notes)
    assert "1 empty cells" in text and "1 cells not a number" in text
    assert "1 values beyond" in text
    assert d.auto is not None and d.auto.all()


def test_binary_and_non_utf8_files_are_one_line_errors(tmp_path: Path) -> None:
    b = tmp_path / "b.csv"
    b.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(LoopFileError, match="binary content"):
        load_loop(_spec(b))
    latin = tmp_path / "l.csv"
    latin.write_bytes("time,sp,pv,op,mode\n0,1,2,3,Hand\xe4\n".encode("latin-1"))
    with pytest.raises(LoopFileError, match="not UTF-8"):
        load_loop(_spec(latin))
    missing = _write(tmp_path / "m.csv", [[0, 1, 2, "AUTO"]], header="time,sp,pv,mode")
    with pytest.raises(LoopFileError, match=r"column\(s\) op not found"):
        load_loop(_spec(missing))
    empty = _write(tmp_path / "e.csv", [])
    with pytest.raises(LoopFileError, match="no data rows"):
        load_loop(_spec(empty))


def test_row_limit_is_refused_with_the_limit_named(tmp_path: Path) -> None:
    p = _write(tmp_path / "long.csv", _loop_rows(500))
    with pytest.raises(LoopFileError, match="more than 400 rows"):
        load_loop(_spec(p, max_rows=400))


def test_iso_time_stamps_and_irregular_sampling_are_resampled(tmp_path: Path) -> None:
    t0 = dt.datetime(2026, 12, 21, tzinfo=dt.UTC)
    rng = np.random.default_rng(5)
    times = np.cumsum(np.concatenate(([0.0], rng.uniform(7.0, 13.0, 299))))
    times[200:] += 100.0  # a 100 s hole
    rows = [
        [(t0 + dt.timedelta(seconds=float(t))).isoformat().replace("+00:00", "Z"), 50, t, 40, "A"]
        for t in times
    ]
    p = _write(tmp_path / "iso.csv", rows)
    d = load_loop(_spec(p))
    assert d.dt == pytest.approx(float(np.median(np.diff(times))), rel=1e-9)
    assert np.allclose(np.diff(d.t), d.dt)
    ok = np.isfinite(d.pv)
    # linear interpolation of the PV (= time in s) onto the grid: PV equals the grid time
    assert np.allclose(d.pv[ok], d.t[ok] + times[0], atol=1e-6)
    assert (~ok).sum() >= 5  # the hole is a gap, not invented data
    assert "resampled" in d.flags and any("resampled onto a uniform" in n for n in d.notes)


def test_parse_times_epoch_and_iso() -> None:
    t = parse_times(["1766275200", "1766275210.5", ""])
    assert t[0] == 1766275200.0 and t[1] == 1766275210.5 and np.isnan(t[2])
    iso = parse_times(["2026-12-21T00:00:00Z", "2026-12-21 00:00:10", "garbage"])
    assert iso[1] - iso[0] == 10.0 and np.isnan(iso[2])


def test_decreasing_time_is_refused_and_a_repeated_row_dropped(tmp_path: Path) -> None:
    rows = _loop_rows(100)
    back = [list(r) for r in rows]
    back[50][0] = "1.0"  # back in time: the column is not a time base
    with pytest.raises(LoopFileError, match="increase strictly"):
        load_loop(_spec(_write(tmp_path / "t.csv", back)))
    twice = [*rows[:51], list(rows[50]), *rows[51:]]  # a row exported twice
    d = load_loop(_spec(_write(tmp_path / "u.csv", twice), auto_values=("AUTO",)))
    assert d.pv.size == 100 and d.dt == 10.0 and "resampled" not in d.flags
    assert any("1 rows with the time stamp of the row before dropped" in n for n in d.notes)


@pytest.mark.parametrize(
    "stamps",
    [
        ["2024/03/05 23:59:50", "2024/03/06 00:00:00", "2024/03/06 00:00:10"],
        ["05/03/2024 23:59:50", "06/03/2024 00:00:00", "06/03/2024 00:00:10"],  # day first
        ["03/05/2024 23:59:50", "03/06/2024 00:00:00", "03/06/2024 00:00:10"],  # month first
        ["3/5/2024 11:59:50 PM", "3/6/2024 12:00:00 AM", "3/6/2024 12:00:10 AM"],
        ["05.03.2024 23:59:50", "06.03.2024 00:00:00", "06.03.2024 00:00:10"],
        ["05-Mar-24 23:59:50", "06-Mar-24 00:00:00", "06-Mar-24 00:00:10"],
        ["2024-3-5 23:59:50", "2024-3-6 0:00:00", "2024-3-6 0:00:10"],  # no zero padding
        ["23:59:50", "00:00:00", "00:00:10"],  # a time of day: past midnight, a day later
        ["2024-03-05 23:59:50.000000000", "2024-03-06 00:00:00.000000000",
         "2024-03-06 00:00:10.000000000"],  # nanoseconds
    ],
)  # fmt: skip
def test_export_time_layouts_read_as_seconds(stamps: list[str]) -> None:
    t = parse_times(stamps)
    assert np.diff(t).tolist() == [10.0, 10.0]


def test_an_unknown_layout_reads_as_no_time_stamps() -> None:
    assert np.isnan(parse_times(["Tuesday noon", "Tuesday one"])).all()


def test_regular_grid_is_untouched() -> None:
    g = to_grid(np.arange(100) * 2.0 + 5.0, {"pv": np.arange(100.0)})
    assert g.dt == 2.0 and g.flags == [] and np.array_equal(g.columns["pv"], np.arange(100.0))


def test_parquet_with_timestamps_and_mode(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = 300
    t = (1_766_275_200 + np.arange(n) * 5) * 10**9
    mode = ["AUTO"] * 200 + ["MAN"] * 100
    tab = pa.table(
        {
            "time": pa.array(t, type=pa.timestamp("ns", tz="UTC")),
            "sp": np.full(n, 50.0),
            "pv": np.sin(np.arange(n) / 9.0),
            "op": np.cos(np.arange(n) / 9.0),
            "mode": mode,
        }
    )
    p = tmp_path / "loop.parquet"
    pq.write_table(tab, p)
    d = load_loop(_spec(p, auto_values=("auto",)))
    assert d.dt == 5.0 and d.pv.size == n
    assert d.auto is not None and d.auto[:200].all() and not d.auto[200:].any()
    with pytest.raises(LoopFileError, match="not found"):
        read_table(p, {"pv": "level"})
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(LoopFileError, match="not a readable Parquet"):
        load_loop(_spec(junk))


def test_folder_glob_and_long_table(tmp_path: Path) -> None:
    for name in ("a", "b"):
        _write(tmp_path / f"{name}.csv", _loop_rows(80))
    (tmp_path / "notes.txt").write_text("not a loop")
    files, root = expand_recording(str(tmp_path))
    assert [f.name for f in files] == ["a.csv", "b.csv"] and root == tmp_path
    specs = specs_from_files(files, root, LoopSpec("", "", COLS))
    assert [s.loop_id for s in specs] == ["a", "b"]
    files, _ = expand_recording(str(tmp_path / "*.csv"))
    assert len(files) == 2
    with pytest.raises(SourceError, match="no files match"):
        expand_recording(str(tmp_path / "*.parquet"))
    long = tmp_path / "long.csv"
    rows = [["FIC101", *r] for r in _loop_rows(80)] + [["LIC7", *r] for r in _loop_rows(90)]
    _write(long, rows, header="loop,time,sp,pv,op,mode")
    ls = specs_from_long_table(long, "loop", LoopSpec("", "", COLS))
    assert [s.loop_id for s in ls] == ["FIC101", "LIC7"]
    assert [load_loop(s).pv.size for s in ls] == [80, 90]


def test_manifest_toml_and_csv(tmp_path: Path) -> None:
    _write(tmp_path / "f1.csv", _loop_rows(80), header="t,setpoint,flow,out,m")
    (tmp_path / "loops.toml").write_text(
        '[[loop]]\nloop = "FIC-1"\nfile = "f1.csv"\ntime = "t"\nsp = "setpoint"\npv = "flow"\n'
        'op = "out"\nmode = "m"\nauto_values = ["AUTO"]\nloop_type = "flow"\nunits = "m3/h"\n'
    )
    (s,) = read_manifest(tmp_path / "loops.toml", LoopSpec("", "", COLS))
    assert s.loop_type == "flow" and s.units == "m3/h" and s.columns.pv == "flow"
    assert load_loop(s).pv.size == 80
    (tmp_path / "loops.csv").write_text(
        "loop,file,time,sp,pv,op,dt,loop_type\nFIC-1,f1.csv,,setpoint,flow,out,2.5,flow\n"
    )
    (c,) = read_manifest(tmp_path / "loops.csv", LoopSpec("", "", Columns()))  # no mode column
    assert c.dt == 2.5 and load_loop(c).dt == 2.5
    bad = tmp_path / "bad.toml"
    bad.write_text('[[loop]]\nloop = "x"\nfile = "f1.csv"\nloop_type = "speed"\n')
    with pytest.raises(SourceError, match="loop 1: loop_type"):
        read_manifest(bad, LoopSpec("", "", COLS))
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(SourceError, match="not a readable manifest"):
        read_manifest(deep, LoopSpec("", "", COLS))


def test_progress_line_counts_only_what_is_left() -> None:
    import io

    from plc_runtime.screening.progress import Progress

    buf = io.StringIO()  # not a terminal: a plain line every 10 %
    p = Progress(100, stream=buf)
    p.restart(20)  # a resumed run: 80 loops done before
    for _ in range(20):
        p.update()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 10 and "20/20 loops" in lines[-1] and "left 0:00" in lines[-1]


def test_a_semicolon_export_with_decimal_commas_and_lines_before_its_header(
    tmp_path: Path,
) -> None:
    """A European export: title lines, then ``TIME;SP;PV;OP;MODE`` with ``12,5`` numbers."""
    p = tmp_path / "eu.csv"
    rows = _loop_rows(150)
    with open(p, "w", newline="", encoding="utf-8") as fh:
        fh.write("Export FIC101, 2024-03-05\nunits;;m3/h;%\n")
        fh.write("time;sp;pv;op;mode\n")
        for r in rows:
            fh.write(";".join(str(c).replace(".", ",") for c in r) + "\n")
    d = load_loop(_spec(p, auto_values=("AUTO",)))
    ref = load_loop(_spec(_write(tmp_path / "us.csv", rows), auto_values=("AUTO",)))
    assert d.pv.size == 150 and np.array_equal(d.pv, ref.pv) and np.array_equal(d.op, ref.op)
    assert d.auto is not None and d.auto.all()
    assert any("header on line 3, cells split by ';', decimal commas read" in n for n in d.notes)


def test_a_tab_separated_export(tmp_path: Path) -> None:
    p = tmp_path / "tab.csv"
    rows = _loop_rows(120)
    with open(p, "w", newline="", encoding="utf-8") as fh:
        fh.write("time\tsp\tpv\top\tmode\n")
        for r in rows:
            fh.write("\t".join(str(c) for c in r) + "\n")
    d = load_loop(_spec(p, auto_values=("AUTO",)))
    assert d.pv.size == 120 and np.isfinite(d.pv).all()
    assert any("cells split by tab" in n for n in d.notes)


def test_an_op_stored_as_a_fraction_of_one_is_read_as_percent(tmp_path: Path) -> None:
    rows = _loop_rows(120)
    frac = [[r[0], r[1], r[2], f"{float(r[3]) / 100:.5f}", r[4]] for r in rows]
    d = load_loop(_spec(_write(tmp_path / "f.csv", frac), auto_values=("AUTO",)))
    ref = load_loop(_spec(_write(tmp_path / "p.csv", rows), auto_values=("AUTO",)))
    assert np.allclose(d.op, ref.op, atol=1e-3)
    assert any("OP read as a fraction of 1" in n for n in d.notes)
    closed = [[r[0], r[1], r[2], "0.3", r[4]] for r in rows]  # a real, constant 0.3 %
    d = load_loop(_spec(_write(tmp_path / "c.csv", closed), auto_values=("AUTO",)))
    assert (d.op == 0.3).all() and not any("fraction" in n for n in d.notes)


@pytest.mark.parametrize(("scale", "unit"), [(1e3, "ms"), (1e6, "us"), (1e9, "ns")])
def test_epoch_milli_micro_and_nanoseconds_read_as_seconds(
    tmp_path: Path, scale: float, unit: str
) -> None:
    rows = _loop_rows(100)
    t0 = 1_703_158_800
    stamped = [[f"{(t0 + float(r[0])) * scale:.0f}", *r[1:]] for r in rows]
    d = load_loop(_spec(_write(tmp_path / "e.csv", stamped), auto_values=("AUTO",)))
    assert d.dt == 10.0 and d.pv.size == 100
    assert f"time stamps read as epoch {unit}" in d.notes
    plain = load_loop(_spec(_write(tmp_path / "s.csv", rows), auto_values=("AUTO",)))
    assert not any("epoch" in n for n in plain.notes)
