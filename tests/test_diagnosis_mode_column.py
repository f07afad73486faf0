"""The mode column found by its name (issue 23: "a MODE column is common in exports"): used
when its values are known, said in a note, never silently half-used; ``--mode none`` opts out."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from plc_runtime.cli import diagnose as cli_diagnose
from plc_runtime.screening.sources import (
    DEFAULT_AUTO_VALUES,
    Columns,
    LoopSpec,
    find_mode_column,
    load_loop,
)


def test_the_cli_default_is_the_readers() -> None:
    """``--auto-values`` left out: the values the readers know as automatic."""
    parser = argparse.ArgumentParser()
    cli_diagnose.add_diagnose_parser(parser.add_subparsers())
    args = parser.parse_args(["diagnose", "--recording", "x.csv"])
    assert tuple(args.auto_values.split(",")) == DEFAULT_AUTO_VALUES


@pytest.mark.parametrize(
    ("header", "pv", "want"),
    [
        (["TIME", "FIC1.PV", "FIC1.SV", "FIC1.MV", "FIC1.MODE"], "FIC1.PV", "FIC1.MODE"),
        (["t", "pv", "sp", "op", "Mode"], "pv", "Mode"),
        (["t", "fic101_pv", "fic101_mode"], "fic101_pv", "fic101_mode"),
        (["t", "FIC1/PV", "FIC1/MODE.ACTUAL"], "FIC1/PV", "FIC1/MODE.ACTUAL"),
        # two loops' modes: the PV's own
        (["t", "A1.PV", "A1.MODE", "B2.MODE"], "A1.PV", "A1.MODE"),
        (["t", "pv", "sp", "op"], "pv", None),
        (["t", "pv", "model", "modes"], "pv", None),  # other words
    ],
)
def test_a_mode_column_is_found_by_its_name(header: list[str], pv: str, want: str | None) -> None:
    got, note = find_mode_column(header, pv)
    assert got == want
    assert (note is None) == (want is None)


def test_two_mode_columns_that_the_pv_does_not_decide_give_none_and_say_so() -> None:
    got, note = find_mode_column(["t", "pv", "A.MODE", "B.MODE"], "pv")
    assert got is None and note is not None and "give --mode" in note


def _export(path: Path, modes: list[str], n: int = 400) -> Path:
    rng = np.random.default_rng(5)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["TIME", "21FIC7.SV", "21FIC7.PV", "21FIC7.MV", "21FIC7.MODE"])
        for k in range(n):
            mode = modes[0] if k < n // 2 else modes[1]
            pv = 50 + rng.normal()
            w.writerow([f"{10 * k}", "50", f"{pv:.3f}", f"{40 + rng.normal():.3f}", mode])
    return path


def _spec(path: Path, mode: str | None = None, find: bool = True) -> LoopSpec:
    cols = Columns(time="TIME", sp="21FIC7.SV", pv="21FIC7.PV", op="21FIC7.MV", mode=mode)
    return LoopSpec(loop_id=path.stem, path=str(path), columns=cols, find_mode=find)


@pytest.mark.parametrize(("modes", "auto_half"), [(("AUT", "MAN"), True), (("Cas", "IMan"), True)])
def test_a_found_column_of_known_values_masks_the_manual_stretch(
    tmp_path: Path, modes: tuple[str, str], auto_half: bool
) -> None:
    d = load_loop(_spec(_export(tmp_path / "x.csv", list(modes))))
    assert d.auto is not None
    assert d.auto[:200].all() and not d.auto[200:].any()
    assert any("21FIC7.MODE (found by its name)" in n for n in d.notes)


def test_a_found_column_of_unknown_codes_is_not_used_and_says_why(tmp_path: Path) -> None:
    d = load_loop(_spec(_export(tmp_path / "x.csv", ["1", "3"])))
    assert d.auto is None  # nothing masked: codes we cannot read
    (note,) = [n for n in d.notes if "21FIC7.MODE" in n]
    assert "values not understood (1, 3)" in note and "--auto-values" in note


def test_a_named_column_is_used_as_told_and_an_unmatched_one_says_its_values(
    tmp_path: Path,
) -> None:
    p = _export(tmp_path / "x.csv", ["1", "3"])
    d = load_loop(_spec(p, mode="21FIC7.MODE"))
    assert d.auto is not None and not d.auto.any()
    (note,) = [n for n in d.notes if "never in automatic" in n]
    assert "mode values: 1, 3" in note


def test_no_mode_column_looked_for_when_told(tmp_path: Path) -> None:
    d = load_loop(_spec(_export(tmp_path / "x.csv", ["AUTO", "MAN"]), find=False))
    assert d.auto is None and not any("MODE" in n for n in d.notes)


def test_the_cli_uses_the_found_column_and_none_opts_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from plc_runtime.cli.main import main

    p = _export(tmp_path / "export_21FIC7.csv", ["AUTO", "MAN"], n=2000)
    common = ["diagnose", "--recording", str(p), "--time", "TIME", "--sp", "21FIC7.SV"]
    common += ["--pv", "21FIC7.PV", "--op", "21FIC7.MV", "--no-quantify", "--json"]
    assert main(common) == 0
    out = capsys.readouterr()
    assert "note: mode column 21FIC7.MODE (found by its name)" in out.err
    with_mode = json.loads(out.out)
    assert main([*common, "--mode", "none"]) == 0
    out = capsys.readouterr()
    assert "MODE" not in out.err
    without = json.loads(out.out)
    manual = [d["quality"]["manual"]["samples"] for d in (with_mode, without)]
    assert manual[0] == pytest.approx(1000, abs=5) and manual[1] == 0
