"""Section ``startup``: what a user waits for at the command line, process start to exit.

Each command runs as a fresh process (``sys.executable -m ...``, this tree on ``PYTHONPATH``),
``REPEATS`` times; the figure is the median wall time. The baseline, measured in the same run
and the same way, is ``python -c pass`` (the interpreter's own start). Measured:

* ``sim-rig --help`` and ``plc-runtime --help`` (aim: <= 0.3 s);
* one study run, ``sim-rig study --scenario kano/undershoot --compensator none --json``
  (aim: <= 1 s), and ``plc-runtime diagnose --no-quantify`` on a recording made here (aim:
  <= 1 s);
* one default DE tuning from the CLI: the ``elapsed_s`` it reports (aim: <= 0.15 s) and its
  ``startup_s`` (scipy and the loop kernel loaded before the tuning's clock starts);
* ``sim-rig study --table --out DIR`` (the 16-seed ensemble) and ``--table --seeds 1`` (the
  table the aim was set for): wall time of the process (aim: <= 5 s), the median of
  :data:`TABLE_REPEATS` runs, and the times that run reports: its rows, the Chapter 2 (moves
  family) rows, and the wait for the PNGs after the rows (a second process draws them while
  the rows run: sim_rig/grid_painter.py).

The numba cache is the user's (``~/.cache/tankrig-numba``), warmed first by
``sim_rig.loop.warm_jit`` as ``make install`` does, so no figure includes a compilation.

Bytecode: a user's Python writes ``.pyc`` files on the first import and reads them afterwards
(``make install`` compiles the venv's). With ``PYTHONDONTWRITEBYTECODE`` set (as on the shared
machine) every process would compile every module it imports from source, so the bench compiles
the bytecode first, into a folder of its own (:data:`PYC_PREFIX`, ``PYTHONPYCACHEPREFIX``), and
runs every command with it; the one study run is also timed without it (``study_run_no_pyc``).
The load average is printed before and after.
"""

from __future__ import annotations

import json
import os
import re
import resource
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path
from typing import Any

from .common import REPO, Entry, conditions

REPEATS = 3
HELP_TARGET_S = 0.3
RUN_TARGET_S = 1.0
DE_TARGET_S = 0.15
TABLE_TARGET_S = 5.0
#: runs of each table command (each ~5 s; the figure is the median)
TABLE_REPEATS = 3


#: where the bench compiles bytecode when Python may not write it (PYTHONDONTWRITEBYTECODE)
PYC_PREFIX = Path.home() / ".cache" / "tankrig-bench-pyc"


def _env(pyc: bool = True) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    if pyc and sys.flags.dont_write_bytecode:
        env["PYTHONPYCACHEPREFIX"] = str(PYC_PREFIX)
    return env


def _bytecode() -> str:
    """Compile the bytecode the commands import when Python would not write it; returns what
    the figures ran with."""
    if not sys.flags.dont_write_bytecode:
        return "written by Python (first import)"
    roots = [
        sysconfig.get_paths()["stdlib"],
        sysconfig.get_paths()["purelib"],
        *(str(REPO / p) for p in ("drivers", "plc_runtime", "sim_rig")),
    ]
    subprocess.run(
        [sys.executable, "-m", "compileall", "-q", "-j", "2", *roots],
        env={**_env(), "PYTHONDONTWRITEBYTECODE": ""},
        capture_output=True,
        check=False,  # a few test files of the standard library do not compile
        timeout=1800,
    )
    return f"compiled by the bench into {PYC_PREFIX} (PYTHONDONTWRITEBYTECODE was set)"


#: CPU seconds (user + system) of the last command timed: under load, wall time is not the
#: command's alone; its CPU time says how much of it is
LAST_CPU = [0.0]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(args: list[str], timeout: float = 600.0, pyc: bool = True) -> tuple[float, str]:
    cpu = _children_cpu()
    t = time.perf_counter()
    out = subprocess.run(
        [sys.executable, *args],
        cwd=REPO,
        env=_env(pyc),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=True,
    )
    wall = time.perf_counter() - t
    LAST_CPU[0] = _children_cpu() - cpu
    return wall, out.stdout


def _median(args: list[str], repeats: int = REPEATS, pyc: bool = True) -> float:
    """The median wall time; :data:`LAST_CPU` becomes the median CPU time."""
    runs = []
    for _ in range(repeats):
        runs.append((_timed(args, pyc=pyc)[0], LAST_CPU[0]))
    LAST_CPU[0] = statistics.median(c for _, c in runs)
    return statistics.median(w for w, _ in runs)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _recording(path: Path) -> None:
    """A recording of the rig with Kano stiction (2000 s), in the runtime's CSV columns."""
    code = (
        "from sim_rig.loop import ClosedLoop\n"
        "t = ClosedLoop(1, stiction=('kano', {'S': 3.0, 'J': 1.0}), seed=1).run(10000)\n"
        f"with open({str(path)!r}, 'w') as f:\n"
        "    f.write('time_s,sp_cm,pv_cm,op_pct\\n')\n"
        "    for k in range(t.n):\n"
        "        f.write(f'{k*0.2:.1f},{t.sp[0,k]:.4f},{t.pv[0,k]:.4f},{t.op[0,k]:.4f}\\n')\n"
    )
    _timed(["-c", code])


def _entry(name: str, value: float, base: float, target: float, note: str, **extra: Any) -> Entry:
    return Entry(
        name,
        value,
        "s wall",
        "python -c pass (same run)",
        base,
        conditions(repeats=REPEATS, bytecode=BYTECODE[0], cpu_s=round(LAST_CPU[0], 3), **extra),
        target=f"<= {target:g} s",
        meets_target=value <= target,
        note=note,
    )


BYTECODE = ["?"]


def _table(name: str, extra: list[str], out_dir: Path, base: float) -> Entry:
    """``sim-rig study --table`` (default: the 16-seed ensemble; ``--seeds 1``: the table of
    issue 26's figures) as one process, with the parts it reports: its rows, the moves rows
    and the PNGs."""
    args = ["-m", "sim_rig.cli", "study", "--table", *extra, "--json", "--out", str(out_dir)]
    runs = []
    for _ in range(TABLE_REPEATS):  # the run of median wall time, with what it reported
        wall, out = _timed(args)
        runs.append((wall, LAST_CPU[0], out))
    runs.sort(key=lambda r: r[0])
    wall, cpu, out = runs[len(runs) // 2]
    md = (out_dir / "table.md").read_text(encoding="utf-8")
    m = re.search(r"Ran in ([0-9.]+) s", md)
    family = float(m.group(1)) if m else float("nan")
    got = json.loads(out)
    rows, plots = float(got["elapsed_s"]), float(got["plots_s"])
    return Entry(
        f"startup.{name}",
        wall,
        "s wall",
        "python -c pass (same run)",
        base,
        conditions(
            table79_s=rows,
            moves_family_s=family,
            plots_s=plots,
            cpu_s=round(cpu, 3),
            seeds=len(got["ensemble"]["seeds"]),
            repeats=TABLE_REPEATS,
            walls_s=[round(r[0], 3) for r in runs],
            bytecode=BYTECODE[0],
        ),
        target=f"<= {TABLE_TARGET_S:g} s",
        meets_target=wall <= TABLE_TARGET_S,
        note=f"sim-rig study --table {' '.join(extra)} (rows and PNGs): {wall:.1f} s (CPU "
        f"{cpu:.1f} s); Table 7.9 rows {rows:.2f} s, the moves-family rows {family:.2f} s, "
        f"then the wait for the {len(got['plots'])} PNGs (drawn meanwhile in a second "
        f"process) {plots:.2f} s; median of {TABLE_REPEATS} runs",
    )


def run(quick: bool = False) -> list[Entry]:
    print(f"  startup: load average {_load()}; bytecode and the kernel cache ...", flush=True)
    BYTECODE[0] = _bytecode()
    _timed(["-c", "from sim_rig.loop import warm_jit; warm_jit()"])
    base = _median(["-c", "pass"])
    entries: list[Entry] = []
    for label, args in (
        ("sim_rig_help", ["-m", "sim_rig.cli", "--help"]),
        ("plc_runtime_help", ["-m", "plc_runtime.cli.main", "--help"]),
    ):
        v = _median(args)
        entries.append(
            _entry(f"startup.{label}", v, base, HELP_TARGET_S, f"{' '.join(args[1:])}: {v:.3f} s")
        )
    study = ["-m", "sim_rig.cli", "study", "--scenario", "kano/undershoot"]
    v = _median([*study, "--compensator", "none", "--json"])
    note = f"one study run {v:.3f} s (CPU {LAST_CPU[0]:.2f} s)"
    entries.append(_entry("startup.study_run", v, base, RUN_TARGET_S, note))
    if sys.flags.dont_write_bytecode:
        v = _median([*study, "--compensator", "none", "--json"], pyc=False)
        note = (
            f"one study run, every module compiled from source: {v:.3f} s (CPU {LAST_CPU[0]:.2f} s)"
        )
        entries.append(_entry("startup.study_run_no_pyc", v, base, RUN_TARGET_S, note))
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        rec = tmp / "rec.csv"
        _recording(rec)
        diag = ["-m", "plc_runtime.cli.main", "diagnose", "--recording", str(rec), "--no-quantify"]
        v = _median([*diag, "--json"])
        entries.append(
            _entry("startup.diagnose", v, base, RUN_TARGET_S, f"diagnose --no-quantify {v:.3f} s")
        )
        de: list[dict[str, Any]] = []
        for _ in range(REPEATS):
            _, out = _timed([*study, "--tune", "de", "--compensator", "de_fir", "--json"])
            de.append(json.loads(out)["tuned"])
        el = statistics.median(d["elapsed_s"] for d in de)
        st = statistics.median(d["startup_s"] for d in de)
        entries.append(
            Entry(
                "startup.de_elapsed_cli",
                el,
                "s wall",
                None,
                None,
                conditions(repeats=REPEATS, startup_s=st),
                target=f"<= {DE_TARGET_S:g} s",
                meets_target=el <= DE_TARGET_S,
                note=f"elapsed_s of sim-rig study --tune de (de_fir, 20 x 10): {el:.3f} s; "
                f"loading scipy and the kernel before it: {st:.2f} s",
            )
        )
        if not quick:
            for name, extra in (("study_table", []), ("study_table_one_seed", ["--seeds", "1"])):
                entries.append(_table(name, extra, tmp / name, base))
    print(f"  startup: load average {_load()} at the end", flush=True)
    return entries
