"""``sim-rig study --table`` over a seed ensemble: the options, the runs, the added sections.

Kept apart from :mod:`sim_rig.study_cli` (which owns the plots, the Chapter 2 family and the
per-seed table layout) so the ensemble, the lag sensitivity, the detector comparison and the
E% breakdown live in one place.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import fidelity as F
from . import report as R
from .ensemble import Ensemble, run_thesis_ensemble, seeds_from
from .study import StudySettings

DEFAULT_SEEDS = 16
DEFAULT_LAGS = "0.25,0.5,1,2,3"


def add_table_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("--table ensemble")
    g.add_argument(
        "--seeds",
        type=int,
        default=DEFAULT_SEEDS,
        help=f"--table: noise seeds --seed, --seed+1, ... (default {DEFAULT_SEEDS}); every cell "
        "is their median with its IQR and, where the seeds split, both modes; 1: one seed",
    )
    g.add_argument(
        "--table-scenarios",
        default="",
        help="--table: only these rig scenarios (comma-separated, e.g. he/overshoot)",
    )
    g.add_argument(
        "--table-compensators",
        default="",
        help="--table: only these Table 7.9 compensators (comma-separated)",
    )
    g.add_argument(
        "--fidelity",
        action="store_true",
        help="--table: also the fidelity study of docs/thesis-reproduction.md (the table at "
        "--lag-sensitivity lags and the approximate inverse's direction detectors; ~10 s more)",
    )
    g.add_argument(
        "--lag-sensitivity",
        default=None,
        help="--table --fidelity: healthy-valve lags (s) for the sensitivity section "
        f"(comma-separated; default {DEFAULT_LAGS}; empty: skip); skipped for a subset",
    )


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _lags(text: str) -> list[float]:
    try:
        lags = [float(x) for x in _names(text)]
    except ValueError:
        raise ValueError(f"--lag-sensitivity: numbers expected, got {text!r}") from None
    for lag in lags:
        if not (math.isfinite(lag) and 0.0 <= lag <= 60.0):
            raise ValueError(f"--lag-sensitivity: lags must be 0..60 s, got {lag}")
    return lags


@dataclass
class TableRun:
    seeds: list[int]
    subset: bool
    default: Ensemble
    bound: Ensemble
    lags: list[float]  # the lag sensitivity's lags (empty: none)
    detectors: bool  # the inverse's direction-detector comparison


def run_table(
    args: argparse.Namespace,
    settings: StudySettings,
    bound: StudySettings,
    progress: Callable[[int, int], None] | None = None,
    before: Callable[[bool], None] | None = None,
    between: Callable[[Ensemble], None] | None = None,
) -> TableRun:
    """The default and bound-rule ensembles (validated options first). ``before(subset)`` is
    called once the options are valid, ``between(default)`` after the first ensemble (the
    figures are drawn from them in a second process while the runs go on)."""
    seeds = seeds_from(settings.seed, args.seeds)
    scenarios = _names(args.table_scenarios)
    compensators = _names(args.table_compensators)
    if args.lag_sensitivity is not None and not args.fidelity:
        raise ValueError("--lag-sensitivity goes with --fidelity (the lag study is part of it)")
    lags = _lags(DEFAULT_LAGS if args.lag_sensitivity is None else args.lag_sensitivity)
    subset = bool(scenarios or compensators)
    _check_names(scenarios, compensators)  # before the runs

    n = len(seeds)

    def part(offset: int) -> Callable[[int, int], None] | None:
        if progress is None:
            return None
        return lambda done, total: progress(offset * n + done, 2 * n)

    scs, comps = scenarios or None, compensators or None
    if before is not None:
        before(subset)
    default = run_thesis_ensemble(settings, seeds, scs, comps, progress=part(0))
    if between is not None:
        between(default)
    alt = run_thesis_ensemble(bound, seeds, scs, comps, progress=part(1))
    fidelity = bool(args.fidelity) and not subset
    return TableRun(seeds, subset, default, alt, lags if fidelity else [], fidelity)


def table_panels(args: argparse.Namespace) -> int:
    """Panels of the table's grids: its scenarios (every rig scenario when not narrowed)."""
    from .scenarios import CASES, RIG_MODELS

    return len(_names(args.table_scenarios)) or len(RIG_MODELS) * len(CASES)


def _check_names(scenarios: list[str], compensators: list[str]) -> None:
    from .scenarios import CASES, RIG_MODELS, THESIS_COMPENSATORS

    rig = {f"{m}/{c}" for m in RIG_MODELS for c in CASES}
    bad = [s for s in scenarios if s not in rig]
    if bad:
        raise ValueError(f"--table-scenarios: not rig scenarios: {', '.join(bad)}")
    bad = [c for c in compensators if c not in THESIS_COMPENSATORS]
    if bad:
        raise ValueError(
            f"--table-compensators: not Table 7.9 compensators: {', '.join(bad)} "
            f"(accepted: {', '.join(THESIS_COMPENSATORS)})"
        )


def sections(run: TableRun, settings: StudySettings) -> tuple[str, dict[str, Any]]:
    """The ensemble sections of table.md and their JSON."""
    ens, alt = run.default, run.bound
    md = (
        f"\n## Table 7.9 over {len(run.seeds)} noise seeds ({run.seeds[0]}–{run.seeds[-1]})\n\n"
        "Every cell: median [25th–75th percentile] over the seeds (thesis in brackets); where "
        "the seeds split into two modes (gap rule of `sim_rig/ensemble.py`: the largest gap "
        "between sorted values, at least 10 % of the seeds on each side, wider than 3 × the "
        "larger side's IQR and 1 point) the share and median of each follow in braces.\n\n"
        + R.ensemble_summary(ens, alt)
        + "\n\n### Cells with two modes (Var%, default)\n\n"
        + R.two_mode_cells(ens)
        + "\n\n### Cells with two modes (Var%, bound rule)\n\n"
        + R.two_mode_cells(alt)
        + "\n\n"
        + R.ensemble_table_7_9(ens)
    )
    if not run.subset:
        md += (
            "\n## Table 7.10 cell by cell, both models (ensemble medians)\n\n"
            "Our rank (the thesis' rank derived from its Table 7.9 averages; for Kano this "
            "equals the printed Table 7.10 unless noted).\n\n"
            + R.table_7_10_by_model(ens.medians())
            + "\n"
        )
    payload: dict[str, Any] = {
        "seeds": run.seeds,
        "cells": _cells_json(ens),
        "cells_saturate_to_bound": _cells_json(alt),
    }
    if not run.subset:
        rows = F.energy_rows(ens.first, settings.window)
        md += (
            f"\n## E%: which signal (seed {run.seeds[0]})\n\n"
            + F.energy_markdown(rows, settings.spec.tank.u0_pct)
            + "\n"
        )
    if run.detectors:
        det = F.detector_study(settings, run.seeds)
        md += (
            "\n## The approximate inverse's direction detector (medians over the seeds)\n\n"
            + F.detector_markdown(det)
            + "\n"
        )
        payload["inverse_detectors"] = [
            {"label": label, "detector": d, "cells": _cells_json(e)} for label, d, e in det
        ]
    if run.lags:
        lag_rows = F.lag_sensitivity(settings, run.seeds, run.lags)
        md += (
            "\n## Sensitivity to the healthy valve's lag (default rule, medians over the seeds)\n\n"
            + F.lag_markdown(lag_rows, settings.spec.tank.valve_lag_s)
            + "\n"
        )
        payload["lag_sensitivity"] = [
            {"valve_lag_s": lag, **dataclasses.asdict(a)} for lag, a, _ in lag_rows
        ]
    return md, payload


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _cells_json(ens: Ensemble) -> list[dict[str, Any]]:
    out = []
    for (comp, scenario), rs in ens.runs.items():
        cols = {}
        for col in rs[0].percentages:
            st = ens.stats(comp, scenario, col)
            cols[col] = {
                "median": _num(st.median),
                "q25": _num(st.q25),
                "q75": _num(st.q75),
                "p10": _num(st.p10),
                "p90": _num(st.p90),
                "n": st.n,
                "modes": None
                if st.modes is None
                else [{"share": m.share, "median": _num(m.median), "n": m.n} for m in st.modes],
                "values": [_num(float(v)) for v in ens.values(comp, scenario, col)],
            }
        out.append({"compensator": comp, "scenario": scenario, "columns": cols})
    return out
