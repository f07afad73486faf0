"""Issue 27: Table 7.9 as a seed ensemble, the valve lag as a parameter, the inverse's detector."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plc_runtime.blocks import BlockParamError, make_compensator
from sim_rig.ensemble import cell_stats, run_ensemble, seeds_from, split_modes, thesis_table
from sim_rig.loop import LoopSpec
from sim_rig.plant import T_LAG, TankParams, TankPlant
from sim_rig.scenarios import get_scenario
from sim_rig.study import StudyResult, StudySettings, compare

SHORT = StudySettings(settle_s=300.0, run_s=200.0)

# ------------------------------------------------------------------ statistics on known inputs


def test_cell_stats_median_and_spread_of_known_values() -> None:
    st = cell_stats([1, 2, 3, 4, 5, 6, 7, 8, 9, float("nan")])
    assert st.n == 9  # the NaN is left out
    assert (st.median, st.q25, st.q75) == (5.0, 3.0, 7.0)
    assert st.p10 == pytest.approx(1.8) and st.p90 == pytest.approx(8.2)
    assert st.iqr == 4.0 and st.modes is None
    empty = cell_stats([float("nan")])
    assert empty.n == 0 and math.isnan(empty.median)


def test_two_clusters_are_split_with_their_shares() -> None:
    # 13 seeds near 22, 3 near 75 (the shape of knocker He overshoot, issue 27)
    values = [21.0, 21.5, 22.0, 22.2, 22.4, 22.5, 22.6, 22.7, 22.8, 23.0, 23.3, 23.6, 24.0]
    values += [74.0, 75.3, 76.0]
    lo, hi = split_modes(values)  # type: ignore[misc]
    assert (lo.n, hi.n) == (13, 3)
    assert lo.share == pytest.approx(13 / 16) and hi.share == pytest.approx(3 / 16)
    assert lo.median == 22.6 and hi.median == 75.3  # the 7th of 13, the 2nd of 3
    st = cell_stats(values)
    assert st.modes == (lo, hi) and st.median == pytest.approx(22.75)


def test_one_outlier_or_a_tight_cluster_is_not_two_modes() -> None:
    # one value far away: fewer than 2 (and 10 %) on one side -> not a mode
    assert split_modes([10.0] * 15 + [90.0]) is None
    # identical values: the gap (0) never exceeds the 1-point floor
    assert split_modes([50.0] * 16) is None
    # two values 0.5 apart with zero spread on each side: under the 1-point floor
    assert split_modes([50.0] * 8 + [50.5] * 8) is None
    # ... but 5 points apart they are two modes
    assert split_modes([50.0] * 8 + [55.0] * 8) is not None
    # too few values
    assert split_modes([1.0, 1.0, 9.0, 9.0, 9.0]) is None


def test_unimodal_samples_are_rarely_split() -> None:
    rng = np.random.default_rng(27)
    flagged = sum(split_modes(rng.normal(80.0, 5.0, 16)) is not None for _ in range(300))
    assert flagged <= 6  # <= 2 % false "two modes" on normal samples of 16
    # a real mixture is found nearly always
    found = sum(
        split_modes(np.concatenate([rng.normal(22, 1.5, 11), rng.normal(75, 3.0, 5)])) is not None
        for _ in range(100)
    )
    assert found >= 95


def test_rule_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="min_share"):
        split_modes([1.0] * 10, min_share=0.6)
    with pytest.raises(ValueError, match="--seeds"):
        seeds_from(1, 0)
    assert seeds_from(5, 3) == [5, 6, 7]


# ------------------------------------------------------------------ the ensemble runner


def test_run_ensemble_runs_each_seed_and_keeps_traces_of_the_first() -> None:
    seen: list[tuple[int, bool]] = []

    def table(s: StudySettings, keep: bool) -> list[StudyResult]:
        seen.append((s.seed, keep))
        return thesis_table(s, keep, ["kano/undershoot"], ["knocker"])

    ens = run_ensemble(table, SHORT, [4, 5, 6])
    assert seen == [(4, True), (5, False), (6, False)]
    runs = ens.runs[("knocker", "kano/undershoot")]
    assert [r.traces is not None for r in runs] == [True, False, False]
    values = ens.values("knocker", "kano/undershoot", "Var%")
    assert len(set(values.tolist())) == 3  # the seeds differ
    (med,) = [r for r in ens.medians() if r.compensator == "knocker"]
    assert med.percentages["Var%"] == pytest.approx(float(np.median(values)))
    # the per-seed values are the plain single-seed study's
    direct = compare(
        [get_scenario("kano/undershoot")],
        [("knocker", [{"a": 30.0, "tau_s": 3.3, "period_s": 6.67}])],
        StudySettings(settle_s=300.0, run_s=200.0, seed=5),
    )[0]
    assert values[1] == direct.percentages["Var%"]


def test_medians_are_each_cells_finite_median_and_stats_are_kept() -> None:
    """``medians`` takes every column's median at once; it must be what ``cell_stats`` says per
    cell, non-finite seeds left out, and a column with no finite seed NaN."""
    from sim_rig.ensemble import Ensemble

    base = thesis_table(SHORT, False, ["kano/undershoot"], ["knocker"])[0]
    columns = {
        "Var%": [3.0, float("nan"), 1.0, 7.0],
        "ISE%": [float("inf"), 2.0, -1.0, 5.0],
        "E%": [float("nan")] * 4,
    }
    rs = [
        dataclasses.replace(base, percentages={c: v[k] for c, v in columns.items()})
        for k in range(4)
    ]
    ens = Ensemble([0, 1, 2, 3], {(base.compensator, base.scenario): rs}, rs)
    (med,) = ens.medians()
    for c, v in columns.items():
        want = cell_stats(v).median
        got = med.percentages[c]
        assert (math.isnan(want) and math.isnan(got)) or got == want, c
    st = ens.stats(base.compensator, base.scenario, "Var%")
    assert ens.stats(base.compensator, base.scenario, "Var%") is st  # computed once
    assert st.median == 3.0


def _study(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``sim-rig study ARGS`` in this process (the console script's own entry point)."""
    from sim_rig.cli import main

    code = main(["study", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_seeds_cli_end_to_end_on_a_subset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = [
        "--table",
        "--table-scenarios",
        "he/overshoot",
        "--table-compensators",
        "knocker",
        "--settle-s",
        "300",
        "--run-s",
        "200",
        "--json",
    ]
    code, stdout, stderr = _study(capsys, *common, "--seeds", "3", "--out", str(tmp_path / "three"))
    assert code == 0, stderr
    data = json.loads(stdout)
    assert data["ensemble"]["seeds"] == [1, 2, 3]
    (cell,) = [c for c in data["ensemble"]["cells"] if c["compensator"] == "knocker"]
    var = cell["columns"]["Var%"]
    assert len(var["values"]) == 3 and var["median"] == pytest.approx(np.median(var["values"]))
    assert var["q25"] <= var["median"] <= var["q75"]
    md = (tmp_path / "three" / "table.md").read_text(encoding="utf-8")
    assert "medians over 3 noise seeds (1–3)" in md and "[" in md
    # --seeds 1: the single-seed table, the same number as the first seed of the ensemble
    code, stdout, stderr = _study(capsys, *common, "--seeds", "1", "--out", str(tmp_path / "one"))
    assert code == 0, stderr
    (cell1,) = [c for c in json.loads(stdout)["ensemble"]["cells"] if c["compensator"] == "knocker"]
    assert cell1["columns"]["Var%"]["values"] == [var["values"][0]]
    assert cell1["columns"]["Var%"]["modes"] is None
    assert "seed 1." in (tmp_path / "one" / "table.md").read_text(encoding="utf-8")


def test_seeds_cli_rejects_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for bad, msg in (
        (["--seeds", "0"], "--seeds must be 1..1000"),
        (["--table-scenarios", "kano/nowhere"], "not rig scenarios"),
        (["--table-compensators", "two_move"], "not Table 7.9 compensators"),
        (["--fidelity", "--lag-sensitivity", "1,x"], "--lag-sensitivity: numbers expected"),
        (["--lag-sensitivity", "1,2"], "--lag-sensitivity goes with --fidelity"),
    ):
        code, _, stderr = _study(capsys, "--table", "--out", str(tmp_path), *bad)
        assert code == 2 and msg in stderr, (bad, stderr)
        assert not any(tmp_path.iterdir())  # rejected before any run or output


# ------------------------------------------------------------------ the valve lag


def test_valve_lag_reaches_the_plant() -> None:
    plant = TankPlant(0.2, 1, TankParams(valve_lag_s=2.0))
    assert plant.kernel_params()[0, T_LAG] == pytest.approx(1.0 - math.exp(-0.2 / 2.0))
    u0 = float(plant.valve[0])
    for _ in range(10):  # 2 s = one time constant
        plant.step(np.array([u0 + 10.0]))
    assert float(plant.valve[0]) - u0 == pytest.approx(10.0 * (1.0 - math.exp(-1.0)))
    with pytest.raises(ValueError, match="valve_lag_s"):
        TankParams(valve_lag_s=-1.0)


def test_valve_lag_option_reaches_the_loop() -> None:
    import argparse

    from sim_rig.study_cli import add_loop_options, settings_from

    p = argparse.ArgumentParser()
    add_loop_options(p)
    assert settings_from(p.parse_args([])).spec.tank.valve_lag_s == TankParams().valve_lag_s
    s = settings_from(p.parse_args(["--valve-lag-s", "3"]))
    assert s.spec.tank.valve_lag_s == 3.0
    # and it changes the closed loop: the same seed, another lag, another limit cycle
    sc = [get_scenario("kano/overshoot")]
    a = compare(sc, [("none", [{}])], SHORT)[0].reference["var"]
    slow = StudySettings(settle_s=300.0, run_s=200.0, spec=LoopSpec(tank=s.spec.tank))
    b = compare(sc, [("none", [{}])], slow)[0].reference["var"]
    assert a != b


# ------------------------------------------------------------------ the inverse's detector


def test_detector_defaults_and_validation() -> None:
    inv = make_compensator("backlash_inverse", 0.2, d_plus=5.0).params
    cr = make_compensator("cr", 0.2, a=5.0).params
    assert (inv.filter_tau_s, inv.hysteresis) == (0.0, 0.0)  # type: ignore[attr-defined]
    assert (cr.filter_tau_s, cr.hysteresis) == (2.0, 2.0)  # type: ignore[attr-defined]
    bads: list[dict[str, Any]] = [
        {"hysteresis": -1.0},
        {"filter_tau_s": 601.0},
        {"constant_s": -0.1},
    ]
    for bad in bads:
        with pytest.raises(BlockParamError):
            make_compensator("backlash_inverse", 0.2, d_plus=5.0, **bad)


def test_raw_sign_detector_trades_stem_movements_for_variance() -> None:
    # Kano overshoot, Table 7.6's d+ = 35: with the raw sign every noise-driven flip of du is a
    # step of 70 %, which strokes the valve hundreds of times in the window but breaks the
    # limit cycle; CR's 2 s / 2 % detector latches and the stem bangs between its bounds.
    # A wrong default (CR's constants) fails the first assertion.
    sc = [get_scenario("kano/overshoot")]
    runs = [
        ("backlash_inverse", [{"d_plus": 35.0}]),
        ("backlash_inverse", [{"d_plus": 35.0, "filter_tau_s": 2.0, "hysteresis": 2.0}]),
    ]
    s = StudySettings(settle_s=600.0, run_s=300.0)
    raw, latched = (r for r in compare(sc, runs, s) if r.compensator == "backlash_inverse")
    assert raw.percentages["SA"] > 5 * latched.percentages["SA"]
    assert raw.percentages["Var%"] > latched.percentages["Var%"] + 10.0


# ------------------------------------------------------------------ the fidelity sections


def test_energy_split_adds_up_to_the_tables_e_pct() -> None:
    from sim_rig.fidelity import energy_rows

    results = thesis_table(SHORT, True, ["kano/overshoot", "kano/deadband"], ["knocker"])
    rows = energy_rows(results, SHORT.window)
    assert len(rows) == 2
    by = {(r.compensator, r.scenario): r for r in results}
    for row in rows:
        r = by[(row["compensator"], row["scenario"])]
        # E% = mean part + fluctuation part, on the E/P signal it is the table's E%
        assert row["stem_mean"] + row["stem_var"] == pytest.approx(row["stem"])
        assert row["stem"] == pytest.approx(r.percentages["E%"], abs=1e-6)
        assert row["command"] == pytest.approx(r.percentages["E_cmd%"], abs=1e-6)


def test_lag_sensitivity_runs_each_lag() -> None:
    from sim_rig.fidelity import lag_markdown, lag_sensitivity

    rows = lag_sensitivity(
        SHORT, [1], [0.5, 3.0], scenarios=["he/overshoot"], compensators=["knocker"]
    )
    assert [lag for lag, _, _ in rows] == [0.5, 3.0]
    assert all(a.cells == 1 for _, a, _ in rows)
    v = [e.values("knocker", "he/overshoot", "Var%")[0] for _, _, e in rows]
    assert v[0] != v[1]
    assert "0.5 (default)" in lag_markdown(rows, 0.5)


def test_printed_table_7_10_is_the_ranking_of_table_7_9() -> None:
    # the He ranks are derived from Table 7.9 the way Table 7.10 ranks Kano; check that way on
    # Kano against the printed table
    from sim_rig.report import thesis_ranks_from_7_9
    from sim_rig.scenarios import thesis_table_7_10

    assert thesis_ranks_from_7_9("kano") == thesis_table_7_10()
