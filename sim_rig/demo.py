"""``sim-rig demo``: kano/undershoot without and with each compensator, table and plots."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .plots import plot_grid, plot_run
from .progress import Progress
from .report import LABELS, metrics_table
from .scenarios import THESIS_COMPENSATORS, get_scenario, thesis_params
from .study import StudySettings, compare


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "demo", help="offline demo: kano/undershoot with every compensator"
    )
    p.add_argument("--out", type=Path, default=Path("demo-output"), help="output folder")
    p.add_argument("--scenario", default="kano/undershoot")


def run(args: argparse.Namespace) -> int:
    settings = StudySettings()
    sc = get_scenario(args.scenario)
    comps: list[tuple[str, list[dict[str, Any]]]] = [("none", [{}])]
    comps += [(c, [thesis_params(sc.model, sc.case)[c]]) for c in THESIS_COMPENSATORS]
    print(
        f"{sc.name}: settling {settings.settle_s:.0f} s of simulated time, then each "
        f"compensator for {settings.run_s:.0f} s (thesis Chapter 7 parameters)"
    )
    results = compare([sc], comps, settings, keep_traces=True, progress=Progress("demo"))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    for r in results:
        assert r.traces is not None
        plot_run(
            r.traces,
            out / f"{r.compensator}.png",
            f"{sc.name}: {LABELS[r.compensator]}",
            switch_s=settings.settle_s,
            last_s=settings.run_s + 600.0,
        )
    plot_grid(
        [(LABELS[r.compensator], r.traces) for r in results if r.traces],
        out / "overview.png",
        f"{sc.name}: every compensator",
        switch_s=settings.settle_s,
    )
    table = metrics_table(results)
    (out / "metrics.md").write_text(table + "\n", encoding="utf-8")
    print(table)
    print(
        f"\nplots and metrics written to {out.resolve()}/ (overview.png, <compensator>.png, "
        "metrics.md)"
    )
    return 0
