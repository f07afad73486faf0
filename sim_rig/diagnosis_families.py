"""The stiction diagnosis on the generated loop families: evidence rows, the fit of the verdict's
weights (train split) and the figures (validation split), for docs/diagnosis.md.

    python -m sim_rig.diagnosis_families --split train --n 800 --out train.json
    python -m sim_rig.diagnosis_families --split train --n 500 --profile dcs10 --out t10.json
    python -m sim_rig.diagnosis_families --fit train.json t10.json   # WEIGHTS, STICTION_AT
    python -m sim_rig.diagnosis_families --split validation --n 300 --out val.json
    python -m sim_rig.diagnosis_families --summarise val.json      # markdown tables

The diagnosis never sees the labels, the valve model or the process parameters; it gets what a
DCS export gives: SP, PV, OP (NaN gaps), the mode mask and the tag.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from plc_runtime.diagnosis import DiagnosisSettings, diagnose, limit_cycle_decides
from plc_runtime.diagnosis.verdict import (
    FEATURES,
    Vote,
    decide,
    loop_class,
    method_decisions,
    stiction_index,
)

from .loop_families import PROFILES, GeneratedLoop, generate


def evaluate(
    n: int, split: str, seed: int = 0, use_tag: bool = True, profile: str = "mixed"
) -> list[dict[str, Any]]:
    return evaluate_loops(generate(n, seed, split, profile=profile), use_tag)


def evaluate_loops(loops: Iterable[GeneratedLoop], use_tag: bool = True) -> list[dict[str, Any]]:
    """Evidence rows of already generated loops (the simulation is most of the time: a refit
    can reuse the loops)."""
    rows: list[dict[str, Any]] = []
    st = DiagnosisSettings(quantify=False)
    for g in loops:
        t0 = time.perf_counter()
        d = diagnose(g.sp, g.pv, g.op, g.case.dt_s, st, auto=g.auto,
                     tag=g.name if use_tag else None)  # fmt: skip
        doc = d.as_dict()
        try:
            json.dumps(doc, allow_nan=False)
            strict_ok = True
        except ValueError:
            strict_ok = False
        c = g.case
        rows.append(
            {
                "name": g.name,
                "label": g.label,
                "loop_type": g.loop_type,
                "loop_type_found": d.loop_type,
                "loop_type_source": d.loop_type_source,
                "valve": c.valve,
                "S": c.S,
                "J": c.J,
                "dt_s": c.dt_s,
                "noise": c.noise,
                "external_osc": c.external_osc is not None,
                "overtuned": c.overtuned,
                "quantised": c.quant_step > 0,
                "compressed": c.compression > 0,
                "manual": c.manual_share > 0,
                "slips": getattr(g, "slips", -1),
                "reversals": getattr(g, "reversals", -1),
                "verdict": d.verdict,
                "index": d.stiction_index,
                "oscillating": d.oscillation.oscillating,
                "regularity": d.oscillation.regularity,
                "cycles": d.oscillation.cycles,
                "period_samples": d.oscillation.period_s / d.dt,
                "integrating": d.process == "integrating",
                "features": d.features,
                "strict_json": strict_ok,
                "seconds": time.perf_counter() - t0,
            }
        )
        print(f"{g.name} {g.label:12s} {d.verdict:12s} {d.stiction_index}", file=sys.stderr)
    return rows


def row_class(r: dict[str, Any]) -> str:
    """The weight class ``diagnose`` used for the row (from the type it found and its source)."""
    return loop_class(r["loop_type_found"], r.get("loop_type_source", "given"))


def fit(rows: list[dict[str, Any]], l2: float = 0.03) -> dict[str, dict[str, float]]:
    """L2-regularised logistic regression per weight class (:func:`row_class`) on the judged
    rows (a class without rows is left out)."""
    out: dict[str, dict[str, float]] = {}
    for cls in sorted({row_class(r) for r in rows if r["features"]}):
        rs = [r for r in rows if r["features"] and row_class(r) == cls]
        # evidence added since a row was written counts 0 (as features() does for absent evidence)
        x = np.array([[r["features"].get(k, 0.0) for k in FEATURES] for r in rs], dtype=np.float64)
        y = np.array([r["label"] == "stiction" for r in rs], dtype=np.float64)

        def nll(w: np.ndarray, x: np.ndarray = x, y: np.ndarray = y) -> float:
            z = w[0] + x @ w[1:]
            return float(np.sum(np.logaddexp(0.0, z) - y * z) + l2 * np.sum(w[1:] ** 2))

        res = minimize(nll, np.zeros(len(FEATURES) + 1), method="L-BFGS-B")
        w = res.x
        out[cls] = {"bias": round(float(w[0]), 3)} | {
            k: round(float(v), 3) for k, v in zip(FEATURES, w[1:], strict=True)
        }
    return out


def _index(w: dict[str, float], f: dict[str, float]) -> float:
    return float(1.0 / (1.0 + np.exp(-(w["bias"] + sum(w[k] * f.get(k, 0.0) for k in FEATURES)))))


def out_of_fold_thresholds(
    rows: list[dict[str, Any]], folds: int = 5, quantile: float = 95.0
) -> dict[str, float]:
    """Per weight class, the ``quantile`` of the index over the healthy loops, each loop's index
    from weights fitted without it (``folds`` folds by loop name, seeded): an in-sample
    quantile is optimistic (a 2-fold check called 9-10 % of the held-out half's healthy loops
    sticky at the in-sample 95th percentile)."""
    names = sorted({r["name"] for r in rows})
    perm = np.random.default_rng(0).permutation(len(names))
    fold = {names[i]: j % folds for j, i in enumerate(perm)}
    idx: dict[str, list[float]] = {}
    for k in range(folds):
        w = fit([r for r in rows if fold[r["name"]] != k])
        for r in rows:
            if fold[r["name"]] == k and r["features"] and r["label"] == "no stiction":
                cls = row_class(r)
                if cls in w:
                    idx.setdefault(cls, []).append(_index(w[cls], r["features"]))
    return {c: round(float(np.percentile(v, quantile)), 3) for c, v in sorted(idx.items())}


def thresholds(rows: list[dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """Per method: HI = 95th percentile over healthy loops (<= 5 % of them called stiction by
    the method alone), LO = 10th percentile over sticky loops (capped below HI)."""
    out: dict[str, tuple[float, float]] = {}
    for k in ("episode_share", "kano_rho", "yamashita_rho"):
        h = [r["features"][k] for r in rows if r["features"] and r["label"] == "no stiction"]
        s = [r["features"][k] for r in rows if r["features"] and r["label"] == "stiction"]
        hi = float(np.percentile(h, 95))
        lo = min(float(np.percentile(s, 10)), 0.5 * hi)
        out[k] = (round(lo, 3), round(hi, 3))
    return out


def rescore(rows: list[dict[str, Any]], guessed_rule: bool = True) -> list[dict[str, Any]]:
    """The verdicts again from the stored evidence with the current weights and thresholds
    (what :func:`~plc_runtime.diagnosis.diagnose` computes; the evidence does not depend on
    them), so a refit can be scored without rerunning the diagnosis. ``guessed_rule`` False
    scores the alternative without diagnose()'s limit-cycle rule for guessed loop types."""
    out = []
    for r in rows:
        f = r["features"]
        if not f:
            out.append(r)
            continue
        votes = []
        if f["oscillating"]:
            si = f["curve_fit"] + 0.5
            cf = "stiction" if si >= 0.6 else "no stiction" if si <= 0.4 else "undecided"
            for name, v in (("horch", f["horch"]), ("bicoherence", f["bicoherence"])):
                dec = "stiction" if v > 0 else "no stiction" if v < 0 else "undecided"
                votes.append(Vote(name, dec, ""))
            votes.append(Vote("curve_fit", cf, ""))
        cls = row_class(r)
        index = stiction_index(f, cls)
        guessed = r.get("loop_type_source") == "guessed from the data"
        lc_decide = limit_cycle_decides(
            bool(f["oscillating"]),
            float(r.get("period_samples") or 0.0),
            float(r.get("cycles") or 0.0),
            bool(r.get("integrating", r["loop_type_found"] == "level")),
            guessed and guessed_rule,
        )
        lc = votes if lc_decide else None
        verdict, _ = decide(index, method_decisions(f, votes), bool(f["oscillating"]), lc, cls)
        out.append(r | {"index": index, "verdict": verdict})
    return out


def _rate(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.1f} %)" if n else "-"


def summarise(rows: list[dict[str, Any]]) -> str:
    def line(label: str, rs: list[dict[str, Any]]) -> str:
        sti = [r for r in rs if r["label"] == "stiction"]
        neg = [r for r in rs if r["label"] == "no stiction"]
        det = sum(r["verdict"] == "stiction" for r in sti)
        fp = sum(r["verdict"] == "stiction" for r in neg)
        inc = sum(r["verdict"] == "inconclusive" for r in rs)
        nj = sum(r["verdict"] == "not judged" for r in rs)
        ok = sum((r["verdict"] == "stiction") == (r["label"] == "stiction") for r in rs)
        return (f"| {label} | {len(rs)} | {_rate(ok, len(rs))} | {_rate(det, len(sti))} | "
                f"{_rate(fp, len(neg))} | {inc} | {nj} |")  # fmt: skip

    lines = [
        "| subset | loops | accuracy | stiction detected | false positives | inconclusive | "
        "not judged |",
        "|---|---|---|---|---|---|---|",
        line("all", rows),
    ]
    for lt in ("flow", "pressure", "level", "temperature", "analyser"):
        lines.append(line(lt, [r for r in rows if r["loop_type"] == lt]))
    for key in ("external_osc", "overtuned", "quantised", "compressed", "manual"):
        lines.append(line(f"with {key.replace('_', ' ')}", [r for r in rows if r[key]]))
    for v in ("kano", "he", "choudhury", "two_layer"):
        lines.append(
            line(f"valve {v} (+ all healthy)", [r for r in rows if r["valve"] in (v, "none")])
        )
    healthy = [r for r in rows if r["label"] == "no stiction"]
    # a dead band shows only where the stem reverses (the OP must cross the band while the stem
    # stands still): a sticky loop whose stem reverses less than twice in the record is not
    # told from a healthy one by any method that reads SP, PV and OP
    few = [r for r in rows if r["label"] == "stiction" and 0 <= r.get("reversals", -1) < 2]
    if few:
        lines.append(line("sticky, stem reverses < 2 times (+ all healthy)", few + healthy))
        seen = [r for r in rows if r["label"] == "no stiction" or r.get("reversals", -1) >= 2]
        lines.append(line("all but those", seen))
    for lo, hi in ((1.0, 3.0), (3.0, 5.0), (5.0, 8.0)):
        sub = [r for r in rows if r["label"] == "stiction" and lo <= r["S"] < hi]
        lines.append(line(f"S {lo:g}-{hi:g} % (+ all healthy)", sub + healthy))
    # S against the measurement noise (both % of span): which misses are physically hard
    for lo, hi in ((0.0, 10.0), (10.0, 30.0), (30.0, 100.0), (100.0, float("inf"))):
        sub = [r for r in rows if r["label"] == "stiction" and "noise" in r
               and lo <= r["S"] / r["noise"] < hi]  # fmt: skip
        if sub:
            top = "+" if hi == float("inf") else f"-{hi:g}"
            lines.append(line(f"S/noise {lo:g}{top} (+ all healthy)", sub + healthy))
    strict_n = sum(r["strict_json"] for r in rows)
    lines += ["", f"strict JSON: {_rate(strict_n, len(rows))} documents pass "
              "json.dumps(allow_nan=False)."]  # fmt: skip
    sec = [r["seconds"] for r in rows]
    lines.append(f"diagnosis time per loop: median {np.median(sec):.2f} s, max {max(sec):.2f} s")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_rig.diagnosis_families", description=__doc__)
    p.add_argument("--split", default="validation", choices=("train", "validation"))
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", default="mixed", choices=PROFILES, help="loop families' profile")
    p.add_argument("--no-tag", action="store_true", help="loop type guessed from the data")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument(
        "--fit", nargs="+", type=Path, default=None, help="rows (train) to fit the weights on"
    )
    p.add_argument("--summarise", nargs="+", type=Path, default=None)
    p.add_argument(
        "--rescore",
        action="store_true",
        help="with --summarise: verdicts again from the stored evidence and the current weights",
    )
    p.add_argument(
        "--no-guessed-rule",
        action="store_true",
        help="with --rescore: without the limit-cycle rule for guessed loop types (comparison)",
    )
    args = p.parse_args(argv)
    if args.fit:
        rows = [r for f in args.fit for r in json.loads(f.read_text(encoding="utf-8"))]
        weights = fit(rows)
        print("WEIGHTS =", json.dumps(weights, indent=1))
        print("STICTION_AT =", json.dumps(out_of_fold_thresholds(rows)))
        print("THRESHOLDS =", json.dumps(thresholds(rows)))
        return 0
    if args.summarise:
        rows = [r for f in args.summarise for r in json.loads(f.read_text(encoding="utf-8"))]
        print(summarise(rescore(rows, not args.no_guessed_rule) if args.rescore else rows))
        return 0
    rows = evaluate(args.n, args.split, args.seed, not args.no_tag, args.profile)
    if args.out:
        args.out.write_text(json.dumps(rows), encoding="utf-8")
    print(summarise(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
