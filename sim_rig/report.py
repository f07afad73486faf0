"""Markdown renderings of study results in the layout of thesis Tables 7.9 and 7.10."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .scenarios import CASES, TABLE_COLUMNS, thesis_table_7_9, thesis_table_7_10
from .study import StudyResult

LABELS = {
    "none": "No compensation",
    "knocker": "Knocker",
    "dither": "Dither",
    "cr": "CR",
    "backlash_inverse": "Approximate inverse",
    "lms_fir": "LMS-FIR",
    "de_fir": "DE-FIR",
}
CASE_LABELS = {
    "deadband": "Deadband",
    "undershoot": "Undershoot",
    "no_offset": "No offset",
    "overshoot": "Overshoot",
}


def _fmt(v: float, col: str) -> str:
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.0f}" if col == "SA" else f"{v:.1f}"


def metrics_table(results: Iterable[StudyResult]) -> str:
    """A plain table of the Table 7.9 columns, one row per run."""
    lines = [
        "| scenario | compensator | " + " | ".join(TABLE_COLUMNS) + " | Var(e) cm² |",
        "|---|---|" + "---|" * (len(TABLE_COLUMNS) + 1),
    ]
    for r in results:
        cells = [_fmt(r.percentages[c], c) for c in TABLE_COLUMNS]
        lines.append(
            f"| {r.scenario} | {r.compensator} | "
            + " | ".join(cells)
            + f" | {r.metrics['var']:.3f} |"
        )
    return "\n".join(lines)


def table_7_9(results: list[StudyResult]) -> str:
    """Per compensator, Kano and He side by side; every cell 'ours (thesis)'."""
    thesis = thesis_table_7_9()
    by = {(r.compensator, r.scenario): r for r in results}
    out = []
    for comp in thesis:
        out.append(f"### {LABELS.get(comp, comp)}\n")
        head = (
            "| case | "
            + " | ".join(f"Kano {c}" for c in TABLE_COLUMNS)
            + " | "
            + " | ".join(f"He {c}" for c in TABLE_COLUMNS)
            + " |"
        )
        out.append(head)
        out.append("|---|" + "---|" * (2 * len(TABLE_COLUMNS)))
        sums: dict[tuple[str, str], list[float]] = {}
        for case in CASES:
            cells = []
            for model in ("kano", "he"):
                r = by.get((comp, f"{model}/{case}"))
                ref = thesis[comp][model][case]
                for j, col in enumerate(TABLE_COLUMNS):
                    ours = r.percentages[col] if r else float("nan")
                    sums.setdefault((model, col), []).append(ours)
                    sums.setdefault((model, col + "_t"), []).append(ref[j])
                    cells.append(f"{_fmt(ours, col)} ({_fmt(ref[j], col)})")
            out.append(f"| {CASE_LABELS[case]} | " + " | ".join(cells) + " |")
        avg = []
        for model in ("kano", "he"):
            for col in TABLE_COLUMNS:
                avg.append(
                    f"{_fmt(float(np.mean(sums[(model, col)])), col)} "
                    f"({_fmt(float(np.mean(sums[(model, col + '_t')])), col)})"
                )
        out.append("| **Average** | " + " | ".join(avg) + " |\n")
    return "\n".join(out)


def ranking(results: list[StudyResult], model: str = "kano") -> dict[str, list[int]]:
    """Table 7.10: rank by mean Var% (high first), mean E% (low first), mean SA (low first)."""
    comps = list(thesis_table_7_10())
    scores: dict[str, tuple[float, float, float]] = {}
    for comp in comps:
        rs = [r for r in results if r.compensator == comp and r.scenario.startswith(model + "/")]
        if not rs:
            continue
        scores[comp] = (
            float(np.mean([r.percentages["Var%"] for r in rs])),
            float(np.mean([r.percentages["E%"] for r in rs])),
            float(np.mean([r.percentages["SA"] for r in rs])),
        )
    ranks: dict[str, list[int]] = {c: [0, 0, 0] for c in scores}
    for col, reverse in ((0, True), (1, False), (2, False)):
        order = sorted(scores, key=lambda c: scores[c][col], reverse=reverse)
        for pos, c in enumerate(order, start=1):
            ranks[c][col] = pos
    return ranks


def table_7_10(results: list[StudyResult]) -> str:
    ours = ranking(results)
    thesis = thesis_table_7_10()
    lines = [
        "| compensator | variability reduction | energy saving | stem movements |",
        "|---|---|---|---|",
    ]
    for comp, t in thesis.items():
        o = ours.get(comp, [0, 0, 0])
        lines.append(
            f"| {LABELS[comp]} | "
            + " | ".join(f"{_ord(o[i])} ({_ord(t[i])})" for i in range(3))
            + " |"
        )
    return "\n".join(lines)


def _ord(n: int) -> str:
    if n <= 0:
        return "n/a"
    return f"{n}{ {1: 'st', 2: 'nd', 3: 'rd'}.get(n, 'th') }".replace(" ", "")
