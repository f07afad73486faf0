"""``plc-runtime diagnose`` on one file as historians and users hand them over (issue 28, "CLI and
files"): binary, BOM header, 1e300 values, empty cells, too many rows, Ctrl-C. Each bad input:
one line, exit 2, no traceback; the running state (here: the verdict) is not corrupted."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plc_runtime.cli.main import main as plc_main
from sim_rig.screening_data import LoopCase, simulate

REPO = Path(__file__).resolve().parent.parent
# the loops are screening_data's: a PI on a first-order process (tau 40 s), a flow-like loop,
# whose type the data alone misread as level (guessed: the verdict then rests on the level
# weights); the files here carry no tag, so the type is given
COLS = ["--time", "time", "--sp", "sp", "--pv", "pv", "--op", "op", "--no-quantify"]
COLS += ["--loop-type", "flow"]


def _sticky(path: Path, bom: bool = False, edit: dict[tuple[int, int], str] | None = None) -> Path:
    d = simulate(np.random.default_rng(7), LoopCase("x", "sticky", 6, 2, 40, 10, 0.1), 720, 10.0)
    rows = [
        [f"{k * 10.0:.1f}", f"{s:.3f}", f"{p:.3f}", f"{o:.3f}", m]
        for k, (s, p, o, m) in enumerate(zip(d["sp"], d["pv"], d["op"], d["mode"], strict=True))
    ]
    for (r, c), v in (edit or {}).items():
        rows[r][c] = v
    with open(path, "w", newline="", encoding="utf-8-sig" if bom else "utf-8") as fh:
        fh.write("time,sp,pv,op,mode\n")
        csv.writer(fh).writerows(rows)
    return path


def _one_line_error(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_clean_file_json_is_strict(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _sticky(tmp_path / "loop.csv")
    assert plc_main(["diagnose", "--recording", str(p), *COLS, "--json"]) == 0
    out = capsys.readouterr().out
    assert "NaN" not in out and "Infinity" not in out
    assert json.loads(out)["verdict"] == "stiction"


def test_bom_header_and_overflow_values_keep_the_verdict(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    edit = {(k, 2): "1e300" for k in range(50, 720, 97)}
    edit[(300, 3)] = ""  # an empty cell
    p = _sticky(tmp_path / "bom.csv", bom=True, edit=edit)
    with np.errstate(over="raise", invalid="raise"):
        assert plc_main(["diagnose", "--recording", str(p), *COLS, "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["verdict"] == "stiction"
    assert "7 values beyond" in cap.err and "1 empty cells" in cap.err
    assert "Warning" not in cap.err and "overflow" not in cap.err


@pytest.mark.parametrize(
    ("content", "expect"),
    [
        (bytes(range(256)) * 16, "binary content"),
        ("time,sp,pv,op\n0,1,2,ä\n".encode("cp1252"), "not UTF-8"),
        (b"time,sp,pv\n0,1,2\n", "op not found"),
        (b"", "empty"),
        (b"time,sp,pv,op\n" + b"".join(b"%d,1,2,3\n" % k for k in range(3)), "samples"),
        (b"time,sp,pv,op\n10,1,2,3\n0,1,2,3\n", "increase strictly"),  # back in time
    ],
)
def test_bad_files_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, expect: str
) -> None:
    p = tmp_path / "bad.csv"
    p.write_bytes(content)
    assert plc_main(["diagnose", "--recording", str(p), *COLS]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert line.startswith("error:") and expect in line


def test_too_many_rows_names_the_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _sticky(tmp_path / "loop.csv")
    assert plc_main(["diagnose", "--recording", str(p), *COLS, "--max-rows", "500"]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "more than 500 rows" in line and "--max-rows" in line


def test_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _sticky(tmp_path / "loop.csv")
    for extra, expect in (
        (["--dt", "-1"], "--dt must be > 0"),
        (["--jobs", "0"], "--jobs must be"),
        (["--auto-values", ","], "--auto-values"),
    ):
        assert plc_main(["diagnose", "--recording", str(p), *COLS, *extra]) == 2
        assert expect in _one_line_error(capsys.readouterr().err)
    missing = tmp_path / "nope.csv"
    assert plc_main(["diagnose", "--recording", str(missing)]) == 2
    assert "no such file" in _one_line_error(capsys.readouterr().err)


def test_ctrl_c_is_one_line_and_exit_130(tmp_path: Path) -> None:
    """SIGINT while the file is being read (a large file): no KeyboardInterrupt traceback."""
    p = tmp_path / "big.csv"
    with open(p, "w", encoding="utf-8") as fh:
        fh.write("time,sp,pv,op\n")
        fh.writelines(f"{k},50,{k % 7},{k % 5}\n" for k in range(1_200_000))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "plc_runtime.cli.main", "diagnose", "--recording", str(p),
         "--time", "time", "--sp", "sp", "--pv", "pv", "--op", "op", "--no-quantify"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    first = proc.stderr.readline()  # "reading ... (N MB)": the read has started
    assert first.startswith("reading "), first
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, 0), err  # 0 only if it finished before the signal
    assert "Traceback" not in err
    if proc.returncode == 130:
        assert _one_line_error(err) == "interrupted"


def test_one_file_imports_no_plotting_arrow_or_dask(tmp_path: Path) -> None:
    p = _sticky(tmp_path / "loop.csv")
    code = (
        "import sys\nfrom plc_runtime.cli.main import main\n"
        f"rc = main(['diagnose', '--recording', {str(p)!r}, *{COLS!r}])\n"
        "heavy = sorted(m for m in ('matplotlib', 'pyarrow', 'dask', 'distributed', 'numba')"
        " if m in sys.modules)\nprint('HEAVY', rc, heavy)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "HEAVY 0 []"


def test_long_table_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _sticky(tmp_path / "one.csv").read_text(encoding="utf-8").splitlines()
    rows = ["loop," + src[0]] + [f"{name},{ln}" for name in ("FIC1", "LIC2") for ln in src[1:]]
    long = tmp_path / "long.csv"
    long.write_text("\n".join(rows) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    args = ["diagnose", "--recording", str(long), "--loop-column", "loop", *COLS]
    assert plc_main([*args, "--out", str(out), "--jobs", "1", "--quiet"]) == 0
    assert "2 loops (0 done before): 2 with stiction" in capsys.readouterr().out
    lines = (out / "results.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["loop"] for x in lines) == ["FIC1", "LIC2"]


def test_a_runtime_recording_is_read_on_its_valve_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The runtime's recording (its column names, no --op): the OP read is command_pct, what the
    valve got; op_pct, the PI output before the compensator, is not the valve's input."""
    d = simulate(np.random.default_rng(7), LoopCase("x", "sticky", 6, 2, 40, 10, 0.1), 720, 10.0)
    p = tmp_path / "run.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "sp_cm", "pv_cm", "op_pct", "command_pct"])
        for k, (s, pv, o) in enumerate(zip(d["sp"], d["pv"], d["op"], strict=True)):
            w.writerow([f"{k * 10.0:.1f}", f"{s:.3f}", f"{pv:.3f}", "50.000", f"{o:.3f}"])
    assert plc_main(["diagnose", "--recording", str(p), "--no-quantify", "--loop-type", "flow",
                     "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["verdict"] == "stiction"
