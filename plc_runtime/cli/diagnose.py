"""``plc-runtime diagnose``: stiction diagnosis of one recording (text report, ``--json``,
``--plot``), or the screening of many loops (a folder, a glob, a long table or a manifest) with a
ranked ``report.html`` (docs/diagnosis.md, docs/screening.md).

Heavy modules (matplotlib, pyarrow, dask) are imported only on the paths that use them.
Every bad input ends with one line on stderr and exit status 2; Ctrl-C and SIGTERM with one line
and status 130 (a screening keeps every finished loop and resumes with the same command).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from typing import Any

from plc_runtime.screening.modes import DEFAULT_AUTO_VALUES

# the runtime's recording: the OP is the valve command (the PI output after the compensator: what
# the valve, and the stiction injected into it, receives; equal to op_pct with no compensator)
RECORDING_COLUMNS = {"time": "time_s", "sp": "sp_cm", "pv": "pv_cm", "op": "command_pct"}
BIG_FILE = 10_000_000  # bytes: say that a long read has started
LOOP_TYPES = ("flow", "level", "pressure", "temperature", "analyser", "auto")


class CsvError(ValueError):
    pass


def add_diagnose_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "diagnose",
        help="diagnose valve stiction from recordings (SP, PV, OP): one loop or a whole plant",
        description="Detect and quantify valve stiction from recorded SP, PV and OP "
        "(docs/diagnosis.md). One file: a text report (--json, --plot). A folder, a glob, "
        "a long table (--loop-column) or --manifest: every loop screened in parallel, results "
        "appended to --out DIR/results.jsonl (resumable), report.html and results.csv "
        "(docs/screening.md). Defaults read the runtime's recording CSV.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--recording", default=None, help="CSV/Parquet file, folder, or quoted glob ('x/*.csv')"
    )
    src.add_argument("--manifest", type=Path, default=None, help="TOML or CSV manifest of loops")
    p.add_argument("--time", default=None, help="time column, s or ISO text (default time_s)")
    p.add_argument("--sp", default=None, help="set-point column (default sp_cm)")
    p.add_argument("--pv", default=None, help="process variable column (default pv_cm)")
    p.add_argument(
        "--op",
        default=None,
        help="controller output column in %% (default command_pct: the valve command)",
    )
    p.add_argument("--dt", type=float, default=None, help="sample time in s (instead of --time)")
    p.add_argument(
        "--mode",
        default=None,
        help="mode column (automatic/manual); default: a column named MODE or TAG.MODE if its "
        "values are known ones; 'none': no mode column",
    )
    p.add_argument(
        "--auto-values",
        default=",".join(DEFAULT_AUTO_VALUES),
        help="mode values meaning automatic, comma-separated, case-blind (default "
        f"{','.join(DEFAULT_AUTO_VALUES)})",
    )
    p.add_argument(
        "--loop-type", choices=LOOP_TYPES, default="auto", help="loop type (default auto)"
    )
    p.add_argument(
        "--tag",
        default=None,
        help="the loop's tag for --loop-type auto (default: an ISA tag such as FIC101 found in "
        "the file name, else in the --pv/--sp/--op column names, else a type word such as "
        "'level' in the file name or the --pv column name)",
    )
    p.add_argument(
        "--loop-column",
        default=None,
        help="the recording is one long table; this column names the loop",
    )
    p.add_argument(
        "--process",
        choices=("auto", "self-regulating", "integrating"),
        default="auto",
        help="process type for the shape tests (default auto)",
    )
    p.add_argument(
        "--model",
        choices=("auto", "kano", "he"),
        default="auto",
        help="stiction model identified (auto: Kano and He, the better fit kept)",
    )
    p.add_argument("--no-quantify", action="store_true", help="skip the identification")
    p.add_argument("--last", type=float, default=None, help="use only the last SECONDS")
    p.add_argument(
        "--max-rows", type=int, default=2_000_000, help="refuse files longer than this (2,000,000)"
    )
    p.add_argument("--json", action="store_true", help="one loop: print the diagnosis as JSON")
    p.add_argument("--plot", type=Path, default=None, help="one loop: write a PNG report")
    p.add_argument("--out", type=Path, default=None, help="screening: output folder (./screening)")
    p.add_argument("--jobs", type=int, default=None, help="screening: worker processes (the CPUs)")
    p.add_argument(
        "--scheduler", default=None, help="screening on a Dask cluster, e.g. tcp://HOST:8786"
    )
    p.add_argument("--quiet", action="store_true", help="screening: no progress output")


class _TerminatedError(Exception):
    pass


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _TerminatedError


def run_diagnose(args: argparse.Namespace) -> int:
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _run(args)
    except (KeyboardInterrupt, _TerminatedError):
        out = getattr(args, "_out_dir", None)
        tail = f"; finished loops are in {out}/results.jsonl, rerun to resume" if out else ""
        print(f"\ninterrupted{tail}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)


def _template(args: argparse.Namespace) -> Any:
    from plc_runtime.screening.sources import Columns, LoopSpec

    no_mode = args.mode is not None and args.mode.strip().lower() == "none"
    cols = Columns(
        time=args.time or RECORDING_COLUMNS["time"],
        sp=args.sp or RECORDING_COLUMNS["sp"],
        pv=args.pv or RECORDING_COLUMNS["pv"],
        op=args.op or RECORDING_COLUMNS["op"],
        mode=None if no_mode else args.mode,
    )
    auto = tuple(a.strip() for a in args.auto_values.split(",") if a.strip())
    return LoopSpec(
        loop_id="",
        path="",
        columns=cols,
        dt=args.dt,
        loop_type=args.loop_type,
        auto_values=auto,
        max_rows=args.max_rows,
        last_s=args.last,
        find_mode=not no_mode,
    )


def _check_args(args: argparse.Namespace) -> None:
    if args.dt is not None and not (args.dt > 0 and args.dt < 1e6):
        raise CsvError(f"--dt must be > 0, got {args.dt}")
    if args.last is not None and not args.last > 0:
        raise CsvError(f"--last must be > 0, got {args.last}")
    if args.max_rows < 100:
        raise CsvError(f"--max-rows must be at least 100, got {args.max_rows}")
    if args.jobs is not None and not 1 <= args.jobs <= 1024:
        raise CsvError(f"--jobs must be 1..1024, got {args.jobs}")
    if not [a for a in args.auto_values.split(",") if a.strip()]:
        raise CsvError("--auto-values needs at least one value")
    if args.tag is not None:
        from plc_runtime.diagnosis.looptype import from_tag

        if from_tag(args.tag) is None:
            raise CsvError(
                f"--tag {args.tag!r} is no ISA controller tag (FIC101, 21LIC1034, PDIC7, ...) "
                "nor a type word (flow, level, pressure, temperature, analyser): give the type "
                "with --loop-type"
            )


def _run(args: argparse.Namespace) -> int:
    from plc_runtime.screening.sources import SourceError, expand_recording

    try:
        _check_args(args)
        if args.manifest is not None:
            if args.tag:
                raise CsvError("--tag names one loop: the screening reads each loop's tag")
            return _screen(args, None)
        files, root = expand_recording(args.recording)
    except (CsvError, SourceError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    single = (
        len(files) == 1
        and root is None
        and args.out is None
        and args.loop_column is None
        and args.scheduler is None
    )
    if single:
        return _single(args, files[0])
    if args.tag:
        print("error: --tag names one loop: the screening reads each loop's tag", file=sys.stderr)
        return 2
    return _screen(args, (files, root))


def _single(args: argparse.Namespace, path: Path) -> int:
    from dataclasses import replace

    from pydantic import ValidationError

    from plc_runtime.diagnosis import DiagnosisInputError
    from plc_runtime.screening.engine import run_engine
    from plc_runtime.screening.sources import load_loop
    from plc_runtime.screening.tables import LoopFileError

    spec = replace(_template(args), loop_id=path.stem, path=str(path))
    try:
        size = path.stat().st_size
    except OSError:
        size = 0
    if size >= BIG_FILE:
        print(f"reading {path} ({size / 1e6:.0f} MB)", file=sys.stderr, flush=True)
    try:
        data = load_loop(spec, progress=_row_progress() if size >= BIG_FILE else None)
        if args.tag:
            data.tag = args.tag  # checked in _check_args
        import numpy as np

        with np.errstate(all="ignore"):
            d = run_engine(data, not args.no_quantify, args.process, args.model)
    except (LoopFileError, DiagnosisInputError, ValidationError, CsvError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    for n in data.notes:
        print(f"note: {n}", file=sys.stderr)
    if args.json:
        from plc_runtime.strict_json import dumps  # the one JSON policy: NaN is null

        print(dumps(d.as_dict(), indent=2))
    else:
        from plc_runtime.diagnosis.report import text_report

        print(text_report(d))
    if args.plot is not None:
        import numpy as np

        from plc_runtime.diagnosis.report import figure

        # the whole record, gaps as NaN (matplotlib breaks the lines there): the diagnosis'
        # window and episodes index the whole record, so dropping bad rows shifted them
        fig = figure(d, data.t - data.t[0], data.sp, data.pv, data.op)
        try:
            fig.savefig(args.plot, dpi=110)
        except OSError as exc:
            print(f"error: cannot write {args.plot}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"plot written to {args.plot}", file=sys.stderr)
    return 0


def _row_progress() -> Any:
    """Rows read so far, on a terminal only."""
    if not sys.stderr.isatty():
        return None

    def show(n: int) -> None:
        sys.stderr.write(f"\r{n:,} rows read\x1b[K")
        sys.stderr.flush()

    return show


def _screen(args: argparse.Namespace, found: tuple[list[Path], Path | None] | None) -> int:
    from plc_runtime.screening.progress import Progress
    from plc_runtime.screening.report import write_csv, write_html
    from plc_runtime.screening.runner import ClusterError, ScreenSettings, screen
    from plc_runtime.screening.sources import (
        SourceError,
        read_manifest,
        specs_from_files,
        specs_from_long_table,
    )

    template = _template(args)
    try:
        if found is None:
            specs = read_manifest(args.manifest, template)
        elif args.loop_column is not None:
            if len(found[0]) != 1:
                raise SourceError("--loop-column needs exactly one long-table file")
            specs = specs_from_long_table(found[0][0], args.loop_column, template)
        else:
            specs = specs_from_files(found[0], found[1], template)
    except SourceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out or Path("screening")
    args._out_dir = out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: cannot create {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    st = ScreenSettings(quantify=not args.no_quantify, process=args.process, model=args.model)
    client = None
    if args.scheduler is not None:
        try:
            from dask.distributed import Client
        except ImportError:
            print(
                "error: --scheduler needs dask.distributed (pip install 'tankrig[cluster]')",
                file=sys.stderr,
            )
            return 2
        try:
            client = Client(args.scheduler, timeout="10s")  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError, ValueError) as exc:
            print(f"error: cannot reach the scheduler {args.scheduler}: {exc}", file=sys.stderr)
            return 2
    jobs = args.jobs or os.cpu_count() or 1
    try:
        from plc_runtime.screening.results import RESULTS, load_done

        n_done = len(load_done(out / RESULTS))
        prog = Progress(len(specs), quiet=args.quiet)
        where = f"the cluster {args.scheduler}" if client is not None else f"{jobs} processes"
        if not args.quiet:
            print(
                f"screening {len(specs)} loops on {where} -> {out}"
                + (f" ({n_done} results there already)" if n_done else ""),
                file=sys.stderr,
            )
        summ = screen(specs, out, st, jobs=jobs, client=client, progress=prog)
    except ClusterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if client is not None:
            client.close()  # type: ignore[no-untyped-call]
    sub = f"Settings: quantify={st.quantify}, process={st.process}, model={st.model}."
    write_html(summ.rows, out / "report.html", sub)
    write_csv(summ.rows, out / "results.csv")
    sti = sum(1 for r in summ.rows if r.get("verdict") == "stiction")
    bad = sum(1 for r in summ.rows if r.get("status") == "error")
    failed = sum(1 for r in summ.rows if r.get("status") == "failed")
    print(
        f"{summ.total} loops ({summ.skipped} done before): {sti} with stiction, "
        f"{bad} with unusable data, {failed} failed; report: {out / 'report.html'}"
    )
    return 0
