"""How well the Hammerstein grid test (:mod:`plc_runtime.diagnosis.hgrid`) separates sticky from
healthy train loops, next to the evidence the diagnosis already has.

    python -m sim_rig.hgrid_study                      # simulates and diagnoses (~4 min)
    python -m sim_rig.hgrid_study --rows rows.pkl      # reuse (or write) the diagnosed rows

The train loops the verdict's weights are fitted on (800 mixed + 500 dcs10, seed 0) and their
quality-step windows (judged only), simulated here; never the validation split.
AUC = P(statistic of a sticky loop > of a healthy one), ties 1/2.
"""

from __future__ import annotations

import argparse
import pickle
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from plc_runtime.diagnosis.hgrid import hammerstein_test

TYPES = ("flow", "pressure", "level", "temperature", "analyser")
OURS = ("reduction", "lr")


def auc(pos: Sequence[float], neg: Sequence[float]) -> float:
    """Mann-Whitney AUC; NaN values dropped; NaN when a side is empty."""
    p = np.asarray([v for v in pos if np.isfinite(v)])
    q = np.asarray([v for v in neg if np.isfinite(v)])
    if p.size == 0 or q.size == 0:
        return float("nan")
    gt = (p[:, None] > q[None, :]).sum() + 0.5 * (p[:, None] == q[None, :]).sum()
    return float(gt / (p.size * q.size))


def diagnosed_rows(cache: Path | None) -> dict[str, dict[str, Any]]:
    if cache is not None and cache.exists():
        rows = pickle.loads(cache.read_bytes())
    else:
        from .diagnosis_families import evaluate_loops
        from .loop_families import generate

        loops = [g for prof, n in (("dcs10", 500), ("mixed", 800))
                 for g in generate(n, 0, "train", profile=prof)]  # fmt: skip
        rows = evaluate_loops(loops, True)
        if cache is not None:
            cache.write_bytes(pickle.dumps(rows))
    return {r["name"]: r for r in rows}


def statistics(windows: list[dict[str, Any]]) -> tuple[list[dict[str, float]], list[float]]:
    out, times = [], []
    for w in windows:
        t0 = time.perf_counter()
        r = hammerstein_test(w["pv"], w["op"], w["dt"], w["lt"] == "level")
        times.append(time.perf_counter() - t0)
        out.append({"reduction": r.reduction, "lr": r.lr, "band": r.band})
    return out, times


def _value(x: Any) -> float:
    return float(x) if x is not None else float("nan")


def table(
    windows: list[dict[str, Any]], ours: list[dict[str, float]], rows: dict[str, dict[str, Any]]
) -> list[str]:
    features = sorted(next(iter(rows.values()))["features"])
    names = list(OURS) + features
    groups: list[tuple[str, list[int]]] = []
    for lt in TYPES:
        groups.append((lt, [i for i, w in enumerate(windows) if w["lt"] == lt]))
    for prof in ("dcs10", "mixed"):
        groups.append((prof, [i for i, w in enumerate(windows) if w["prof"] == prof]))
    groups.append(("all", list(range(len(windows)))))

    def value(i: int, name: str) -> float:
        if name in OURS:
            return ours[i][name]
        return _value(rows[windows[i]["name"]]["features"].get(name))

    lines = ["| evidence | " + " | ".join(g for g, _ in groups) + " |"]
    lines.append("|---" * (len(groups) + 1) + "|")
    for name in names:
        cells = []
        for _, idx in groups:
            pos = [value(i, name) for i in idx if windows[i]["label"] == "stiction"]
            neg = [value(i, name) for i in idx if windows[i]["label"] != "stiction"]
            cells.append(f"{auc(pos, neg):.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    # partial gain: sticky loops the diagnosis misses against all healthy ones
    lines.append("")
    lines.append("partial AUC (missed sticky vs healthy), reduction / lr, n missed:")
    for g, idx in groups:
        missed = [i for i in idx if windows[i]["label"] == "stiction"
                  and rows[windows[i]["name"]]["verdict"] != "stiction"]  # fmt: skip
        healthy: list[int] = [i for i in idx if windows[i]["label"] != "stiction"]
        a = [auc([ours[m][k] for m in missed], [ours[m][k] for m in healthy]) for k in OURS]
        lines.append(f"  {g}: {a[0]:.2f} / {a[1]:.2f}  (n {len(missed)})")
    # healthy loops that could look sticky: a sinusoidal load, an over-tuned controller
    lines.append("")
    red = np.asarray([o["reduction"] for o in ours])
    sticky = np.asarray([w["label"] == "stiction" for w in windows])
    for flag in ("external_osc", "overtuned"):
        has = np.asarray([bool(rows[w["name"]][flag]) for w in windows])
        h, rest, s = red[~sticky & has], red[~sticky & ~has], red[sticky]
        lines.append(
            f"healthy with {flag} (n {h.size}): median reduction {np.nanmedian(h):.4f}, "
            f"other healthy {np.nanmedian(rest):.4f}, sticky {np.nanmedian(s):.4f}; "
            f"AUC sticky vs these {auc(list(s), list(h)):.2f}"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=Path, default=None, help="pickle of diagnosed rows (cache)")
    a = ap.parse_args(argv)
    from .looptype_fit import train_windows

    windows = [w for w in train_windows() if w["judged"]]
    ours, times = statistics(windows)
    rows = diagnosed_rows(a.rows)
    print(f"{len(windows)} judged train windows")
    print("\n".join(table(windows, ours, rows)))
    t = np.asarray(times) * 1e3
    lens = np.asarray([w["pv"].size for w in windows])
    print(f"run time: median {np.median(t):.1f} ms, 95th pct {np.percentile(t, 95):.1f} ms, "
          f"max {t.max():.1f} ms (windows of {lens.min()}-{lens.max()} samples)")  # fmt: skip


if __name__ == "__main__":
    main()
