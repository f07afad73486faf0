"""Table 7.9 over an ensemble of noise seeds: the median of every cell, its spread, its modes.

One noise seed picks one realisation of a loop whose limit cycle and compensated behaviour can
be bistable (issue 27: knocker He overshoot gives Var% ~ 22 in some seeds and ~ 75 in others), so
a single seed's table can land in either mode by chance. :func:`run_ensemble` runs the whole
table once per seed (``seed, seed + 1, ...``; :func:`run_thesis_ensemble` runs the seeds as one
batch: the same values, 2.1-2.8 times faster here, docs/thesis-reproduction.md) and
:func:`cell_stats` summarises each cell:

* **median** and the **IQR** (25th-75th percentile) and p10-p90 of the per-seed values;
* **two modes** by a gap rule: sort the n values; among the splits that leave at least
  ``max(2, ceil(min_share * n))`` values on each side take the one at the largest gap between
  neighbours; the cell is bimodal when that gap exceeds ``gap_factor`` times the larger of the
  two sides' IQRs (and at least ``floor`` points). Defaults: min_share 0.1, gap_factor 3,
  floor 1 point, n >= 6. The shares and medians of both sides are then reported.

For a unimodal (normal) sample of 16 the largest admissible gap is typically under one standard
deviation and each side's IQR about 0.7 of one, so a gap of three IQRs is rare (a test draws
seeded normal samples); two well-separated clusters pass it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from plc_runtime.control import metrics as M

from .loop import ClosedLoop
from .plant import SeedStreams
from .scenarios import (
    CASES,
    RIG_MODELS,
    THESIS_COMPENSATORS,
    Scenario,
    get_scenario,
    thesis_params,
)
from .study import (
    START_LEVEL_CM,
    StudyResult,
    StudySettings,
    compare,
    run_branch,
    stack_params,
    window_metrics,
)

#: the Table 7.9 columns summarised per cell
COLUMNS = ("ISE%", "max_e%", "Var%", "E%", "E_cmd%", "SA")

TableRunner = Callable[[StudySettings, bool], list[StudyResult]]


@dataclass(frozen=True)
class Mode:
    """One side of a two-mode split: its share of the values and its median."""

    share: float
    median: float
    n: int


@dataclass(frozen=True)
class CellStats:
    n: int
    median: float
    q25: float
    q75: float
    p10: float
    p90: float
    modes: tuple[Mode, Mode] | None  # low mode first; None: one mode (or too few values)

    @property
    def iqr(self) -> float:
        return self.q75 - self.q25


def split_modes(
    values: ArrayLike,
    min_share: float = 0.1,
    gap_factor: float = 3.0,
    floor: float = 1.0,
    min_n: int = 6,
) -> tuple[Mode, Mode] | None:
    """The two modes of ``values`` by the gap rule of the module docstring, or None."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    x = x[np.isfinite(x)]
    n = x.size
    if not 0.0 <= min_share < 0.5 or gap_factor <= 0.0 or floor < 0.0:
        raise ValueError("split_modes: need 0 <= min_share < 0.5, gap_factor > 0, floor >= 0")
    if n < max(min_n, 4):
        return None
    side = max(2, math.ceil(min_share * n))
    if 2 * side > n:
        return None
    # split after index i: left x[: i + 1], right x[i + 1 :]
    cuts = np.arange(side - 1, n - side)
    gaps = x[cuts + 1] - x[cuts]
    i = int(cuts[int(np.argmax(gaps))])
    gap = float(x[i + 1] - x[i])
    left, right = x[: i + 1], x[i + 1 :]
    spread = max(_iqr(left), _iqr(right), floor)
    if gap <= gap_factor * spread:
        return None
    return (
        Mode(left.size / n, float(np.median(left)), int(left.size)),
        Mode(right.size / n, float(np.median(right)), int(right.size)),
    )


def _iqr(x: np.ndarray) -> float:
    q75, q25 = np.percentile(x, [75.0, 25.0])
    return float(q75 - q25)


def cell_stats(
    values: ArrayLike, min_share: float = 0.1, gap_factor: float = 3.0, floor: float = 1.0
) -> CellStats:
    """Median, IQR, p10-p90 and the two modes (if any) of one cell's per-seed values; the
    non-finite values are left out (``n`` counts the finite ones)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        nan = float("nan")
        return CellStats(0, nan, nan, nan, nan, nan, None)
    p10, q25, med, q75, p90 = (float(v) for v in np.percentile(x, [10, 25, 50, 75, 90]))
    modes = split_modes(x, min_share, gap_factor, floor)
    return CellStats(int(x.size), med, q25, q75, p10, p90, modes)


def thesis_table(
    settings: StudySettings,
    keep_traces: bool = False,
    scenarios: Sequence[str] | None = None,
    compensators: Sequence[str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[StudyResult]:
    """Table 7.9 for one seed: every thesis compensator (Chapter 7 parameters, updated by
    ``overrides[compensator]``) in every rig scenario, or the given subsets (rig scenario names
    like ``"he/overshoot"``, compensator names); the same runs as ``study_cli.full_table``."""
    results: list[StudyResult] = []
    for scs, runs in _table_runs(scenarios, compensators, overrides):
        results += compare(scs, runs, settings, keep_traces=keep_traces)
    return results


Runs = list[tuple[str, list[dict[str, Any]]]]


def _table_runs(
    scenarios: Sequence[str] | None,
    compensators: Sequence[str] | None,
    overrides: Mapping[str, Mapping[str, Any]] | None,
) -> list[tuple[list[Scenario], Runs]]:
    """Per stiction model: its scenarios and the (compensator, per-scenario params) runs."""
    names = list(scenarios) if scenarios else [f"{m}/{c}" for m in RIG_MODELS for c in CASES]
    comps = list(compensators) if compensators else list(THESIS_COMPENSATORS)
    for c in comps:
        if c not in THESIS_COMPENSATORS:
            accepted = ", ".join(THESIS_COMPENSATORS)
            raise ValueError(f"{c!r} is not a Table 7.9 compensator: {accepted}")
    unknown = [n for n in names if n.split("/")[0] not in RIG_MODELS]
    if unknown:
        raise ValueError(f"not rig scenarios: {', '.join(unknown)}")
    extra = overrides or {}
    out = []
    for model in RIG_MODELS:
        scs = [get_scenario(n) for n in names if n.split("/")[0] == model]
        if not scs:
            continue
        runs: Runs = [("none", [{}] * len(scs))]
        runs += [
            (c, [{**thesis_params(model, s.case)[c], **extra.get(c, {})} for s in scs])
            for c in comps
        ]
        out.append((scs, runs))
    return out


def thesis_table_seeds(
    settings: StudySettings,
    seeds: Sequence[int],
    scenarios: Sequence[str] | None = None,
    compensators: Sequence[str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[list[StudyResult]]:
    """:func:`thesis_table` (no traces) for every seed, the seeds run as one batch: per
    stiction model one settled batch of seeds x scenarios (seed-major), each seed's block
    drawing its own noise stream (:class:`~sim_rig.plant.SeedStreams`). The results are those
    of :func:`thesis_table` with ``settings.seed = seed``, value for value (a test)."""
    if not seeds:
        raise ValueError("thesis_table_seeds needs at least one seed")
    per_seed: list[list[StudyResult]] = [[] for _ in seeds]
    for scs, runs in _table_runs(scenarios, compensators, overrides):
        for k, rows in enumerate(_compare_seeds(scs, runs, settings, list(seeds))):
            per_seed[k] += rows
    return per_seed


def _seeded_loop(
    n: int, seeds: list[int], settings: StudySettings, stiction: tuple[str, dict[str, Any]]
) -> ClosedLoop:
    loop = ClosedLoop(
        n * len(seeds),
        settings.spec,
        stiction=stiction,
        seed=seeds[0],
        start_level_cm=START_LEVEL_CM,
    )
    loop.transmitter.rng = SeedStreams(seeds, [n] * len(seeds))
    loop.run(settings.settle_steps, sp=settings.spec.tank.h0_cm, record=False)
    return loop


def _compare_seeds(
    scenarios: list[Scenario], runs: Runs, settings: StudySettings, seeds: list[int]
) -> list[list[StudyResult]]:
    """:func:`sim_rig.study.compare` for several seeds in one batch (element k * n + i: seed k,
    scenario i); per seed its rows in compare's order."""
    n, ns = len(scenarios), len(seeds)
    model = scenarios[0].model
    params: dict[str, Any] = {
        k: np.tile(np.array([s.params[k] for s in scenarios]), ns) for k in scenarios[0].params
    }
    params.update(settings.stiction_options)
    loop = _seeded_loop(n, seeds, settings, (model, params))
    healthy = _seeded_loop(1, seeds, settings, ("none", {}))
    healthy_m = window_metrics(run_branch(healthy, np.arange(ns), "none", {}, settings), settings)
    healthy_e = {k: np.repeat(np.asarray(v), n) for k, v in healthy_m.items()}
    idx = np.arange(n * ns)
    ref_m = window_metrics(run_branch(loop, idx, "none", {}, settings), settings)
    out: list[list[StudyResult]] = [[] for _ in seeds]
    for name, per_scenario in runs:
        if name == "none":
            m = ref_m
        else:
            batch = stack_params(per_scenario * ns)
            m = window_metrics(run_branch(loop, idx, name, batch, settings), settings)
        pct = M.thesis_percentages(m, ref_m, healthy_e)
        for k in range(ns):
            for i, sc in enumerate(scenarios):
                e = k * n + i
                out[k].append(
                    StudyResult(
                        sc.name,
                        name,
                        per_scenario[i] if name != "none" else {},
                        _at(m, e),
                        _at(ref_m, e),
                        _at(healthy_m, k),
                        _at(pct, e),
                        None,
                    )
                )
    return out


def _at(m: Mapping[str, Any], i: int) -> dict[str, float]:
    return {k: float(np.asarray(v).reshape(-1)[i]) for k, v in m.items()}


def seeds_from(first: int, count: int) -> list[int]:
    if not 1 <= count <= 1000:
        raise ValueError(f"--seeds must be 1..1000, got {count}")
    return [first + k for k in range(count)]


@dataclass
class Ensemble:
    """Per (compensator, scenario) the results of every seed, in seed order."""

    seeds: list[int]
    runs: dict[tuple[str, str], list[StudyResult]]
    first: list[StudyResult]  # the first seed's results (with traces, for the figures)
    # cell statistics already computed: the report asks for the same cell several times
    _stats: dict[tuple[str, str, str], CellStats] = dataclasses.field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def values(self, compensator: str, scenario: str, column: str) -> np.ndarray:
        return np.array(
            [r.percentages[column] for r in self.runs[(compensator, scenario)]], dtype=float
        )

    def stats(self, compensator: str, scenario: str, column: str) -> CellStats:
        key = (compensator, scenario, column)
        if key not in self._stats:
            self._stats[key] = cell_stats(self.values(compensator, scenario, column))
        return self._stats[key]

    def medians(self) -> list[StudyResult]:
        """One result per cell whose percentages and raw metrics are the per-seed medians (for
        the Table 7.9/7.10 renderings of :mod:`sim_rig.report`)."""
        out = []
        for rs in self.runs.values():
            columns = list(rs[0].percentages)
            per_seed = np.array([[r.percentages[c] for c in columns] for r in rs], dtype=float)
            pct = dict(zip(columns, _finite_medians(per_seed), strict=True))
            out.append(
                dataclasses.replace(
                    rs[0],
                    percentages=pct,
                    metrics=_median_dict([r.metrics for r in rs]),
                    reference=_median_dict([r.reference for r in rs]),
                    healthy=_median_dict([r.healthy for r in rs]),
                    traces=None,
                )
            )
        return out


def _finite_medians(per_seed: np.ndarray) -> list[float]:
    """Per column (seeds in rows), the median of its finite values, as :func:`cell_stats`
    gives it (NaN where none is finite), for every column at once."""
    x = np.where(np.isfinite(per_seed), per_seed, np.nan)
    out = np.full(x.shape[1], np.nan)
    some = np.isfinite(x).any(axis=0)
    out[some] = np.nanmedian(x[:, some], axis=0)
    return [float(v) for v in out]


def _median_dict(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def run_ensemble(
    table: TableRunner,
    settings: StudySettings,
    seeds: Sequence[int],
    progress: Callable[[int, int], None] | None = None,
) -> Ensemble:
    """Run ``table(settings_with_seed, keep_traces)`` once per seed (traces for the first)."""
    if not seeds:
        raise ValueError("an ensemble needs at least one seed")
    per_seed = []
    for k, seed in enumerate(seeds):
        per_seed.append(table(dataclasses.replace(settings, seed=seed), k == 0))
        if progress:
            progress(k + 1, len(seeds))
    return _assemble(list(seeds), per_seed)


#: seeds per batch of :func:`run_thesis_ensemble` (16 seeds x 4 scenarios: 64 loops a batch)
SEED_BATCH = 16


def run_thesis_ensemble(
    settings: StudySettings,
    seeds: Sequence[int],
    scenarios: Sequence[str] | None = None,
    compensators: Sequence[str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Ensemble:
    """The Table 7.9 ensemble of :func:`run_ensemble` with :func:`thesis_table`, faster: the
    first seed alone with traces (for the figures), the others :data:`SEED_BATCH` seeds at a
    time as one batch (:func:`thesis_table_seeds`). The same values (a test)."""
    if not seeds:
        raise ValueError("an ensemble needs at least one seed")
    first = dataclasses.replace(settings, seed=seeds[0])
    per_seed = [thesis_table(first, True, scenarios, compensators, overrides)]
    if progress:
        progress(1, len(seeds))
    rest = list(seeds[1:])
    for j in range(0, len(rest), SEED_BATCH):
        part = rest[j : j + SEED_BATCH]
        per_seed += thesis_table_seeds(settings, part, scenarios, compensators, overrides)
        if progress:
            progress(len(per_seed), len(seeds))
    return _assemble(list(seeds), per_seed)


def _assemble(seeds: list[int], per_seed: list[list[StudyResult]]) -> Ensemble:
    runs: dict[tuple[str, str], list[StudyResult]] = {}
    for k, results in enumerate(per_seed):
        for r in results:
            runs.setdefault((r.compensator, r.scenario), []).append(
                r if k == 0 else dataclasses.replace(r, traces=None)
            )
    return Ensemble(seeds, runs, per_seed[0])


def bimodal_cells(ens: Ensemble, column: str = "Var%") -> list[tuple[str, str, CellStats]]:
    """Every (compensator, scenario) whose ``column`` has two modes."""
    out = []
    for comp, scenario in ens.runs:
        st = ens.stats(comp, scenario, column)
        if st.modes is not None:
            out.append((comp, scenario, st))
    return out


def fmt_cell(st: CellStats, column: str = "Var%") -> str:
    """'median [q25-q75]' (SA without decimals); with two modes appended ' {a% ~m1 | b% ~m2}'."""
    if st.n == 0:
        return "n/a"
    d = 0 if column == "SA" else 1
    text = f"{st.median:.{d}f} [{st.q25:.{d}f}–{st.q75:.{d}f}]"
    if st.modes is not None:
        lo, hi = st.modes
        text += f" {{{lo.share:.0%} ≈{lo.median:.{d}f} \\| {hi.share:.0%} ≈{hi.median:.{d}f}}}"
    return text


def mean_abs_dev(pairs: Iterable[tuple[float, float]]) -> tuple[float, int, int]:
    """(mean |ours - thesis|, cells, cells over 15) over (ours, thesis) pairs."""
    d = np.array([abs(a - b) for a, b in pairs], dtype=float)
    if d.size == 0:
        return float("nan"), 0, 0
    return float(d.mean()), int(d.size), int(np.sum(d > 15.0))
