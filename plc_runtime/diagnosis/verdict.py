"""The verdict from evidence: a stiction index in [0, 1] and the rule that reads it.

Evidence (``features``): the no-limit-cycle methods on every judged window (:mod:`.stuck`:
stick-slip episodes, share of OP travel and rate, Kano's stuck ratio, Yamashita's ratio;
:mod:`.slopes`: Damarla's slope deficit and the jump share; :mod:`.kinks`: the level's slope
kinks, integrating loops only; :mod:`.hgrid`: the Hammerstein grid's reduction and likelihood
ratio, and its relative reductions at three rates and its linear share, self-regulating loops
only) and,
on an oscillating window only, the limit-cycle tests (He's curve-fit index, Horch's and
Choudhury's decisions). A window that does not oscillate contributes ``oscillating = 0``: a
data fact, weighed like the others, not a "no".

Index: a logistic model per weight class (``fast`` = flow and pressure, ``integrating`` =
level, ``lagging`` = temperature and analyser; a type guessed from the data takes its class),
``index = 1 / (1 + exp(-(b + w . features)))``, with weights fitted (L2-regularised maximum
likelihood) on the *train* split of the generated loop families (:mod:`sim_rig.loop_families`,
both profiles, the loops diagnosed with their tags) and
checked on the validation split; the command that refits them and the figures are in
docs/diagnosis.md. The weights below are its output.

Rule: ``index >= STICTION_AT[class]`` stiction, ``<= STICTION_AT[class] - NO_STICTION_GAP`` no
stiction; in between the
method decisions (:func:`method_decisions`, thresholds also from the train split) are read: if
one says stiction and another no stiction the evidence conflicts (``inconclusive``), otherwise
the verdict is "no stiction" (weak evidence). On an oscillating window of an *integrating*
loop whose cycle is resolved (``limit_cycle_decides`` in the package: >= 50 samples a period,
>= 15 periods) the published limit-cycle tests (Horch, He, Choudhury) decide when they are not
tied, except that a margin of one vote (one test, or two against one) does not overrule an
index whose log-odds are :data:`CLEAR_INDEX_LOGIT` beyond the class's threshold (the bar's He
20/8 valve: index 0.9998, He's curve fit on the level reading the cycle as a sine); the
generated level families hold too few sticky limit cycles to weigh them (the fitted curve-fit
weight came out negative there), while on the rig's integrating tank they were validated by the
sweep (docs/diagnosis.md); a tie falls back to the index. :func:`plc_runtime.diagnosis.diagnose`
passes them too for an oscillating window of a loop whose type is only guessed from the data
(the rig's tank, whose process "auto" may misjudge). Before it required a resolved cycle this
rule cost false positives on the generated families (train dcs10 untagged: 13.1 % instead of
5.6 %); on DCS-shaped data (720 samples at 10 s) it no longer applies (docs/diagnosis.md,
fourth round). ``STICTION_AT[class]`` is the
95th percentile of the out-of-fold index over the class's healthy train loops (about 5 % false
positives on loops the weights were not fitted on).
A window the quality step cannot judge is ``not judged`` (no index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..diagnosis_types import VERDICTS
from .hgrid import REL_RATES

# per class, the index at or above which the verdict is stiction: the 95th percentile of the
# out-of-fold index over the class's healthy train loops (5 folds: an in-sample percentile is
# optimistic); no stiction at or below 0.2 less
STICTION_AT: dict[str, float] = {
    "fast": 0.627,
    "integrating": 0.614,
    "lagging": 0.704,
}
NO_STICTION_GAP = 0.2
# a margin of one limit-cycle vote does not overrule an index whose log-odds are this far beyond
# the class's threshold (docs/diagnosis.md, fifth round)
CLEAR_INDEX_LOGIT = 2.0
FEATURES = ("episode_share", "episode_rate", "kano_rho", "yamashita_rho", "oscillating",
            "curve_fit", "horch", "bicoherence", "slope_deficit", "jump_share",
            "kink_consistency", "kink_share", "hgrid", "hgrid_lr",
            *(f"hgrid_rel{rate}" for rate in REL_RATES), "hgrid_linear")  # fmt: skip

# fitted by: python -m sim_rig.diagnosis_families --fit train.json (docs/diagnosis.md)
WEIGHTS: dict[str, dict[str, float]] = {
    "fast": {
        "bias": -2.109,
        "episode_share": -3.112,
        "episode_rate": 0.529,
        "kano_rho": -1.688,
        "yamashita_rho": 0.876,
        "oscillating": -2.017,
        "curve_fit": 6.876,
        "horch": 0.459,
        "bicoherence": -0.204,
        "slope_deficit": -0.792,
        "jump_share": 5.155,
        "kink_consistency": 0.0,
        "kink_share": 0.0,
        "hgrid": 0.619,
        "hgrid_lr": 0.101,
        "hgrid_rel1": 7.665,
        "hgrid_rel2": -1.27,
        "hgrid_rel4": 0.045,
        "hgrid_linear": -1.593,
    },
    "integrating": {
        "bias": -1.831,
        "episode_share": 2.243,
        "episode_rate": -0.359,
        "kano_rho": 7.393,
        "yamashita_rho": 0.943,
        "oscillating": -0.106,
        "curve_fit": 0.314,
        "horch": 0.0,
        "bicoherence": -0.76,
        "slope_deficit": -1.054,
        "jump_share": -0.922,
        "kink_consistency": 0.998,
        "kink_share": 3.418,
        "hgrid": 0.999,
        "hgrid_lr": 0.09,
        "hgrid_rel1": 0.0,
        "hgrid_rel2": 0.0,
        "hgrid_rel4": 0.0,
        "hgrid_linear": 0.0,
    },
    "lagging": {
        "bias": -0.523,
        "episode_share": -5.031,
        "episode_rate": -0.306,
        "kano_rho": 7.435,
        "yamashita_rho": 0.441,
        "oscillating": -1.696,
        "curve_fit": 3.053,
        "horch": 1.043,
        "bicoherence": -0.722,
        "slope_deficit": -1.27,
        "jump_share": 1.207,
        "kink_consistency": 0.0,
        "kink_share": 0.0,
        "hgrid": 1.008,
        "hgrid_lr": 0.137,
        "hgrid_rel1": -1.357,
        "hgrid_rel2": 3.076,
        "hgrid_rel4": 3.908,
        "hgrid_linear": -6.794,
    },
}
# per-method decision thresholds (stiction at or above HI, no stiction at or below LO), printed
# by the same --fit on the same train loops as WEIGHTS (they only choose between "inconclusive"
# and "no stiction" between the index's two thresholds, and label each method's evidence)
THRESHOLDS: dict[str, tuple[float, float]] = {
    "episode_share": (0.0, 0.254),
    "kano_rho": (0.0, 0.571),
    "yamashita_rho": (0.273, 1.0),
}

LOOP_CLASS = {"flow": "fast", "pressure": "fast", "level": "integrating",
              "temperature": "lagging", "analyser": "lagging"}  # fmt: skip


def loop_class(loop_type: str, source: str = "given") -> str:
    """The weight class of a loop type, whatever chose it (``source`` is accepted for the
    record: a class fitted apart on the loops whose type only the data chose did worse on the
    train split than the found type's class, 61.8 against 65.2 % accuracy)."""
    return LOOP_CLASS.get(loop_type, "fast")


@dataclass(frozen=True)
class Vote:
    test: str
    decision: str  # "stiction" | "no stiction" | "undecided" | "not applicable"
    evidence: str


def vote_dict(v: Vote) -> dict[str, Any]:
    return {"test": v.test, "decision": v.decision, "evidence": v.evidence}


def _dec(d: str | None) -> float:
    return 1.0 if d == "stiction" else -1.0 if d == "no stiction" else 0.0


def features(
    episode_share: float,
    episode_rate_per_h: float,
    kano_rho: float,
    yamashita_rho: float,
    oscillating: bool,
    curve_fit_si: float | None,
    horch: str | None,
    bicoherence: str | None,
    slope_ratio: float | None = None,
    jump_share: float | None = None,
    kink_consistency: float | None = None,
    kink_share: float | None = None,
    hgrid_reduction: float | None = None,
    hgrid_lr: float | None = None,
    hgrid_relative: tuple[float, ...] = (),
    hgrid_linear_share: tuple[float, ...] = (),
) -> dict[str, float]:
    """The evidence as finite numbers (undefined evidence counts 0; the slope ratio enters as
    its deficit ``1 - clip(ratio, 0, 1)``, so an undefined ratio is not evidence; the slope
    kinks of :mod:`.kinks` are read on integrating loops only, 0 elsewhere; the Hammerstein
    grid's residual reduction enters as ``log10(0.001 + reduction) + 3`` (0 for none, about 1
    at 1 %, 2 at 10 %: the reductions of sticky loops span decades) and its likelihood ratio
    as ``log(1 + lr)``; its relative reductions at the recorded rate and decimated by 2 and 4
    enter as they are, ``hgrid_rel1``, ``hgrid_rel2``, ``hgrid_rel4``, on self-regulating
    loops only: on the level loops of the train families they separated no better than the
    plain reduction (out-of-fold AUC 0.71 against 0.70) and their fit moved the class's
    threshold, dcs10 level detection 43 -> 33 %; an empty ``hgrid_relative`` counts 0); and,
    self-regulating loops too, ``hgrid_linear``, the mean over those rates of the share of the
    AR residual the linear OP model explains (a sticky valve's OP explains less of the PV than a
    healthy one's; one mean rather than three rates: as good out of fold, and one weight)."""

    def fin(x: float | None) -> float:
        return float(x) if x is not None and math.isfinite(x) else 0.0

    feats = {
        "episode_share": fin(episode_share),
        "episode_rate": math.log1p(fin(episode_rate_per_h)),
        "kano_rho": fin(kano_rho),
        "yamashita_rho": fin(yamashita_rho),
        "oscillating": 1.0 if oscillating else 0.0,
        # an undefined SI counts 0 (as SI 0.5: undecided), not -0.5 (which reads as SI 0, "no")
        "curve_fit": curve_fit_si - 0.5
        if oscillating and curve_fit_si is not None and math.isfinite(curve_fit_si)
        else 0.0,
        "horch": _dec(horch) if oscillating else 0.0,
        "bicoherence": _dec(bicoherence) if oscillating else 0.0,
        "slope_deficit": 1.0 - min(max(fin(slope_ratio), 0.0), 1.0)
        if slope_ratio is not None and math.isfinite(slope_ratio)
        else 0.0,
        "jump_share": fin(jump_share),
        "kink_consistency": fin(kink_consistency),
        "kink_share": fin(kink_share),
        "hgrid": math.log10(1e-3 + max(fin(hgrid_reduction), 0.0)) + 3.0,
        "hgrid_lr": math.log1p(max(fin(hgrid_lr), 0.0)),
    }
    relative = hgrid_relative or (None,) * len(REL_RATES)
    for rate, v in zip(REL_RATES, relative, strict=True):
        feats[f"hgrid_rel{rate}"] = max(fin(v), 0.0)
    feats["hgrid_linear"] = _mean_share(hgrid_linear_share)
    return feats


def _mean_share(shares: tuple[float, ...]) -> float:
    """The mean of the defined shares, clipped to [0, 1]; 0 when none is defined."""
    ok = [v for v in shares if math.isfinite(v)]
    return min(max(sum(ok) / len(ok), 0.0), 1.0) if ok else 0.0


def stiction_index(feats: dict[str, float], loop_class: str) -> float:
    w = WEIGHTS[loop_class]
    z = w["bias"] + sum(w.get(k, 0.0) * feats.get(k, 0.0) for k in FEATURES)
    return 1.0 / (1.0 + math.exp(-max(min(z, 50.0), -50.0)))


def method_decisions(feats: dict[str, float], votes: list[Vote]) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, (lo, hi) in THRESHOLDS.items():
        if hi >= 1.0:
            # the healthy train loops reach the top of this ratio's range: it cannot tell
            out[name] = "undecided"
            continue
        v = feats[name]
        out[name] = "stiction" if v >= hi else "no stiction" if v <= lo else "undecided"
    for vote in votes:
        out[vote.test] = vote.decision
    return out


def _logit(p: float) -> float:
    p = min(max(p, 1e-12), 1.0 - 1e-12)
    return math.log(p / (1.0 - p))


def _one_vote_against_clear_index(margin: int, index: float, cls: str) -> bool:
    """True when the limit-cycle tests' majority is one vote (``margin`` +1 or -1) and the
    index says the opposite clearly: its log-odds at least :data:`CLEAR_INDEX_LOGIT` beyond the
    class's threshold (odds e^2, about 7 times the threshold's). Two tests that agree against
    none always decide."""
    beyond = _logit(index) - _logit(STICTION_AT[cls])
    if margin == -1:
        return beyond >= CLEAR_INDEX_LOGIT
    if margin == 1:
        return beyond <= -CLEAR_INDEX_LOGIT
    return False


def decide(
    index: float,
    decisions: dict[str, str],
    oscillating: bool,
    limit_cycle_votes: list[Vote] | None = None,
    cls: str = "fast",
) -> tuple[str, str]:
    """(verdict, reason) from the index and the methods' decisions (see the module docs).

    ``limit_cycle_votes`` (given for an oscillating window of an integrating loop): when more of
    them say stiction than no stiction, or the reverse, they decide, unless the margin is one
    vote and the index clearly says the opposite (:func:`_one_vote_against_clear_index`; see
    the module docs)."""
    yes = sorted(k for k, v in decisions.items() if v == "stiction")
    no = sorted(k for k, v in decisions.items() if v == "no stiction")
    osc = "oscillating" if oscillating else "not oscillating (a data fact, not a 'no')"
    ev = (
        f"stiction index {index:.2f}; for: {', '.join(yes) or '-'}; against: {', '.join(no) or '-'}"
    )
    if limit_cycle_votes:
        y = [v.test for v in limit_cycle_votes if v.decision == "stiction"]
        n = [v.test for v in limit_cycle_votes if v.decision == "no stiction"]
        if len(y) != len(n) and not _one_vote_against_clear_index(len(y) - len(n), index, cls):
            verdict = "stiction" if len(y) > len(n) else "no stiction"
            return verdict, (
                f"integrating loop with a limit cycle: the limit-cycle tests decide "
                f"({len(y)} for: {', '.join(y) or '-'}; {len(n)} against: {', '.join(n) or '-'}); "
                f"{ev}"
            )
    if index >= STICTION_AT[cls]:
        return "stiction", f"{ev}; {osc}"
    if index <= STICTION_AT[cls] - NO_STICTION_GAP:
        return "no stiction", f"{ev}; {osc}"
    if yes and no:
        return "inconclusive", f"the evidence conflicts: {ev}; {osc}"
    return "no stiction", f"{ev} (weak evidence for stiction); {osc}"


__all__ = ["FEATURES", "VERDICTS", "Vote", "decide", "features", "loop_class", "stiction_index",
           "vote_dict"]  # fmt: skip
