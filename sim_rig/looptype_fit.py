"""The fit of the loop-type guess (:func:`plc_runtime.diagnosis.looptype.from_data`): a
multinomial logistic model over :data:`~plc_runtime.diagnosis.looptype.FEATURES` on the judged
windows of the train split, and its 5-fold check by loop (issue 23).

    python -m sim_rig.looptype_fit                  # prints the constants and the check
    python -m sim_rig.looptype_fit --save w.pkl     # ... and keeps the windows for a rerun
    python -m sim_rig.looptype_fit w.pkl            # from kept windows

The windows are the analysis windows the quality step chooses on the train split (800 mixed
+ 500 dcs10 loops, the verdict's own fit rows; about 2.5 min to simulate): dicts with ``pv``,
``op``, ``dt``, ``lt`` (true type), ``prof``, ``label``, ``judged``. Train split only.
"""

from __future__ import annotations

import argparse
import pickle
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plc_runtime.diagnosis.looptype import GUESSES, MIN_SAMPLES_ARX, data_features

Array = NDArray[np.float64]
# the true type's class, as an index of GUESSES
CLASS_OF = {"flow": 0, "pressure": 0, "level": 1, "temperature": 2, "analyser": 2}
LAMBDA = 0.01  # L2 on the standardised weights (chosen on the 5-fold check: 0.003-0.03 alike)


def fit(x: Array, y: NDArray[np.int64], lam: float = LAMBDA) -> tuple[Array, Array, Array]:
    """(mean, std, weights): standardise, then gradient descent on the mean cross-entropy +
    ``lam`` |w|^2 / 2 (the bias not penalised)."""
    mu, sd = x.mean(axis=0), x.std(axis=0)
    sd[sd <= 0] = 1.0
    z = np.column_stack([np.ones(len(x)), (x - mu) / sd])
    k = len(GUESSES)
    w = np.zeros((z.shape[1], k))
    t = np.eye(k)[y]
    penal = np.ones((z.shape[1], 1))
    penal[0] = 0.0
    for _ in range(3000):
        s = z @ w
        s -= s.max(axis=1, keepdims=True)
        p = np.exp(s)
        p /= p.sum(axis=1, keepdims=True)
        w -= 0.5 * (z.T @ (p - t) / len(z) + lam * penal * w)
    return mu, sd, w.T


def predict(model: tuple[Array, Array, Array], x: Array) -> NDArray[np.int64]:
    mu, sd, w = model
    return np.asarray((w[:, 0] + ((x - mu) / sd) @ w[:, 1:].T).argmax(axis=1))


def train_windows() -> list[dict[str, Any]]:
    """The quality step's windows of the train loops the verdict's weights are fitted on."""
    from plc_runtime.diagnosis.quality import assess

    from .loop_families import generate

    out: list[dict[str, Any]] = []
    for prof, n in (("dcs10", 500), ("mixed", 800)):
        for g in generate(n, 0, "train", profile=prof):
            q, sp, pv, op = assess(g.sp, g.pv, g.op, g.case.dt_s, np.asarray(g.auto, bool))
            out.append({"name": g.name, "prof": prof, "lt": g.loop_type, "label": g.label,
                        "dt": g.case.dt_s, "judged": q.judged, "sp": sp, "pv": pv,
                        "op": op})  # fmt: skip
    return out


def load(
    path: str | None, save: str | None = None
) -> tuple[Array, NDArray[np.int64], list[dict[str, Any]]]:
    if path is None:
        every = train_windows()
        if save:
            with open(save, "wb") as f:
                pickle.dump(every, f)
    else:
        with open(path, "rb") as f:
            every = pickle.load(f)
    wins = [w for w in every if w["judged"] and len(w["pv"]) >= MIN_SAMPLES_ARX]
    x = np.array([data_features(np.asarray(w["pv"], float), np.asarray(w["op"], float),
                                float(w["dt"])) for w in wins])  # fmt: skip
    y = np.array([CLASS_OF[w["lt"]] for w in wins])
    return x, y, wins


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("windows", nargs="?", help="kept windows (default: simulate them)")
    ap.add_argument("--save", help="keep the simulated windows in this pickle")
    ap.add_argument("--folds", type=int, default=5)
    a = ap.parse_args(argv)
    x, y, wins = load(a.windows, a.save)
    out = np.zeros(len(y), dtype=int)
    fold = np.arange(len(y)) % a.folds  # one window per loop: folds by loop
    for f in range(a.folds):
        out[fold == f] = predict(fit(x[fold != f], y[fold != f]), x[fold == f])
    print(f"{a.folds}-fold check by loop, {len(y)} windows (rows: true class, columns: guess)")
    for c, name in enumerate(GUESSES):
        counts = [int(np.sum((y == c) & (out == g))) for g in range(len(GUESSES))]
        print(f"  {name:9s} {counts}  right {100 * counts[c] / max(1, sum(counts)):.1f} %")
    for prof in ("dcs10", "mixed"):
        for label in ("stiction", "no stiction"):
            m = np.array([w["prof"] == prof and w["label"] == label for w in wins])
            per = " ".join(
                f"{GUESSES[c]} {100 * np.mean(out[m & (y == c)] == c):.1f}"
                for c in range(len(GUESSES))
                if np.any(m & (y == c))
            )
            print(f"  {prof} {label}: {per}")
    mu, sd, w = fit(x, y)
    np.set_printoptions(precision=4, suppress=True, linewidth=100, floatmode="fixed")
    print("FEATURE_MEAN =", repr(mu))
    print("FEATURE_STD =", repr(sd))
    print("WEIGHTS =", repr(w))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
