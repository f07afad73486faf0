"""Stiction diagnosis from recorded SP, PV and OP: pure functions on numpy arrays, no I/O.

Entry point::

    from plc_runtime.diagnosis import diagnose, DiagnosisSettings
    d = diagnose(sp, pv, op, dt=10.0, auto=mode == "AUTO", tag="FIC101")
    d.verdict          # "stiction" | "no stiction" | "inconclusive" | "not judged"
    d.stiction_index   # float in [0, 1], or None when not judged
    d.as_dict()        # strict JSON: quality flags, every method's evidence, S and J

Steps: :mod:`.quality` (gaps, manual mode, saturation, quantisation, ...; the analysed window),
:mod:`.looptype` (flow / level / ... from the setting, the tag or the data), :mod:`.stem` and
:mod:`.stuck` (methods that need no limit cycle: stick-slip episodes, Kano 2004, Yamashita 2006),
:mod:`.oscillation` (Thornhill's ACF regularity) and on oscillating windows :mod:`.horch`,
:mod:`.curvefit` (He et al. 2007), :mod:`.bicoherence` (Choudhury), then :mod:`.verdict` (the
stiction index) and :mod:`.identify` (Hammerstein S, J with intervals). docs/diagnosis.md
describes methods, thresholds and the measured figures.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from ..diagnosis_types import VERDICTS, LoopType, ProcessType
from ..strict_json import json_safe
from . import looptype
from .bicoherence import BicoherenceResult, bicoherence_test
from .curvefit import CurveFitResult, curve_fit_test
from .hgrid import HGridResult, hammerstein_test
from .horch import HorchResult, horch_test
from .identify import Identification, IdentifySettings, identify, linear_time_constant
from .kinks import kink_test
from .oscillation import Oscillation, detect_oscillation
from .quality import Quality, QualitySettings, assess
from .signals import DiagnosisInputError, block_means, check_dt, fitted_block
from .slopes import SlopeResult, slope_test
from .stem import StemProxy, stem_proxy
from .stuck import EpisodeResult, ShapeResult, StuckResult, episode_test, kano_test, yamashita_test
from .verdict import (
    Vote,
    decide,
    features,
    loop_class,
    method_decisions,
    stiction_index,
    vote_dict,
)

MIN_SAMPLES = 64
#: the published limit-cycle tests (Horch, He's curve fit, Choudhury's bicoherence) overrule the
#: index only on a cycle resolved as in the data they were shown on: at least this many samples
#: a period (fewer: a sampled sine is a few straight segments, which the curve fit reads as a
#: triangle) and this many periods in the window (the bicoherence's segments, a stable ACF)
LC_MIN_PERIOD_SAMPLES = 50.0
LC_MIN_CYCLES = 15.0


def limit_cycle_decides(
    oscillating: bool, period_samples: float, cycles: float, integrating: bool, guessed: bool
) -> bool:
    """Whether the limit-cycle tests decide the verdict (when they are not tied) instead of
    the index: on an oscillating window of an integrating loop, or of a loop whose type is
    only guessed from the data (the rig's tank, whose process "auto" may misjudge), if the
    cycle is resolved (:data:`LC_MIN_PERIOD_SAMPLES`, :data:`LC_MIN_CYCLES`). Without that
    condition the rule cost false positives on the generated families: train dcs10 untagged
    13.1 % instead of 5.6 %, for 2.6 % more detected (docs/diagnosis.md)."""
    return (
        oscillating
        and (integrating or guessed)
        and period_samples >= LC_MIN_PERIOD_SAMPLES
        and cycles >= LC_MIN_CYCLES
    )


class DiagnosisSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    process: ProcessType = Field(
        "auto",
        description="auto: from the loop type (level: integrating, others self-regulating); "
        "for an unknown type on an oscillating window, integrating if the identified time "
        "constant exceeds ``integrating_ratio`` oscillation periods",
    )
    loop_type: LoopType = Field("auto", description="auto: from the tag prefix, else the data")
    integrating_ratio: float = Field(2.0, gt=0.0, description="see ``process``")
    quantify: bool = Field(True, description="run the Hammerstein identification")
    identify: IdentifySettings = Field(default_factory=IdentifySettings)
    quality: QualitySettings = Field(default_factory=QualitySettings)
    min_amplitude: float = Field(0.0, ge=0.0, description="PV amplitude below which: not osc.")
    min_episodes_to_quantify: int = Field(
        2, ge=1, description="identify S, J on a non-oscillating window with this many episodes"
    )


@dataclass
class Diagnosis:
    verdict: str
    reason: str
    dt: float
    n_samples: int
    process: str  # the process type used by the tests
    oscillation: Oscillation
    op_oscillation: Oscillation
    horch: HorchResult | None
    curve_fit: CurveFitResult | None
    curve_fit_other: CurveFitResult | None  # the same test on the other signal (information)
    bicoherence: BicoherenceResult | None
    identification: Identification | None
    votes: list[Vote] = field(default_factory=list)
    stiction_index: float | None = None
    loop_type: str = "flow"
    loop_type_source: str = "given"
    quality: Quality | None = None
    kano: StuckResult | None = None
    episodes: EpisodeResult | None = None
    yamashita: ShapeResult | None = None
    proxy: StemProxy | None = None
    features: dict[str, float] = field(default_factory=dict)
    decisions: dict[str, str] = field(default_factory=dict)
    slopes: SlopeResult | None = None
    hgrid: HGridResult | None = None
    #: the sample time the evidence without a limit cycle (stem proxy, episodes, Kano,
    #: Yamashita, slopes, kinks, grid) was read at: ``dt``, or block means of a faster record
    evidence_dt: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        def d(x: Any) -> Any:
            return None if x is None else x.as_dict()

        osc = d(self.oscillation)
        methods: dict[str, Any] = {
            "stick_slip_episodes": d(self.episodes),
            "kano_2004": d(self.kano),
            "yamashita_2006": d(self.yamashita),
            "damarla_2022": d(self.slopes),
            "hammerstein_grid": d(self.hgrid),
            "horch": d(self.horch),
            "curve_fit": d(self.curve_fit),
            "curve_fit_other_signal": d(self.curve_fit_other),
            "bicoherence": d(self.bicoherence),
        }
        for name, dec in self.decisions.items():
            key = {"episode_share": "stick_slip_episodes", "kano_rho": "kano_2004",
                   "yamashita_rho": "yamashita_2006"}.get(name, name)  # fmt: skip
            if isinstance(methods.get(key), dict):
                methods[key]["decision"] = dec
        p = self.proxy
        doc: dict[str, Any] = json_safe(
            {
                "verdict": self.verdict,
                "stiction_index": self.stiction_index,
                "reason": self.reason,
                "loop_type": self.loop_type,
                "loop_type_source": self.loop_type_source,
                "dt_s": self.dt,
                "n_samples": self.n_samples,
                "process": self.process,
                "quality": d(self.quality) or {"flags": []},
                "oscillation": osc,
                "op_oscillation": d(self.op_oscillation),
                "stem_proxy": None
                if p is None
                else {
                    "kind": p.kind,
                    "band": p.tol,
                    "gain": p.gain,
                    "lag_samples": p.lag,
                    "sample_s": self.evidence_dt or self.dt,
                    "op_noise": p.op_noise,
                },
                "methods": methods,
                "evidence": self.features,
                "votes": [vote_dict(v) for v in self.votes],
                "tests": {
                    "horch": d(self.horch),
                    "curve_fit": d(self.curve_fit),
                    "curve_fit_other_signal": d(self.curve_fit_other),
                    "bicoherence": d(self.bicoherence),
                },
                "identification": d(self.identification),
            }
        )
        return doc


def _record(x: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise DiagnosisInputError(f"{name} must be one-dimensional, got shape {a.shape}")
    if a.size < MIN_SAMPLES:
        raise DiagnosisInputError(f"{name} has {a.size} samples; at least {MIN_SAMPLES} are needed")
    if np.isinf(a).any():
        raise DiagnosisInputError(f"{name} contains infinite values (use NaN for gaps)")
    return a


def _auto_mask(auto: ArrayLike | None, n: int) -> NDArray[np.bool_] | None:
    if auto is None:
        return None
    a = np.asarray(auto)
    if a.ndim != 1 or a.size != n:
        raise DiagnosisInputError(f"auto must be a 1-D mask of {n} samples, got shape {a.shape}")
    if a.dtype != np.bool_:
        if not np.isin(a, (0, 1)).all():
            raise DiagnosisInputError("auto must be boolean (True = automatic mode)")
        a = a.astype(bool)
    return np.asarray(a, dtype=np.bool_)


def _not_oscillation(reason: str) -> Oscillation:
    return Oscillation(False, float("nan"), 0.0, 0.0, 0.0, 0.0, reason)


def diagnose(
    sp: ArrayLike,
    pv: ArrayLike,
    op: ArrayLike,
    dt: float,
    settings: DiagnosisSettings | None = None,
    *,
    auto: ArrayLike | None = None,
    tag: str | None = None,
) -> Diagnosis:
    """Diagnose one loop from equally spaced samples of SP, PV and OP (see the module docs).

    NaN samples are gaps; ``auto`` (optional, True = automatic mode) excludes manual stretches;
    ``tag`` (the loop's name) lets the loop type be read from its ISA prefix."""
    st = settings or DiagnosisSettings()
    dt = check_dt(dt)
    sp_a, pv_a, op_a = _record(sp, "sp"), _record(pv, "pv"), _record(op, "op")
    if not sp_a.size == pv_a.size == op_a.size:
        raise DiagnosisInputError(
            f"sp, pv and op must have the same length, got {sp_a.size}, {pv_a.size}, {op_a.size}"
        )
    mask = _auto_mask(auto, pv_a.size)
    q, sp_w, pv_w, op_w = assess(sp_a, pv_a, op_a, dt, mask, st.quality)
    lt, lt_src = looptype.resolve(st.loop_type, tag, pv_w, op_w, dt, st.process)
    if not q.judged:
        none = _not_oscillation("not analysed: " + q.reason)
        return Diagnosis(
            "not judged", f"the data cannot be judged: {q.reason}", dt, pv_a.size, st.process,
            none, none, None, None, None, None, None, loop_type=lt, loop_type_source=lt_src,
            quality=q,
        )  # fmt: skip
    err = sp_w - pv_w
    osc = detect_oscillation(err, dt, min_amplitude=st.min_amplitude)
    op_osc = detect_oscillation(op_w, dt)
    period = osc.period_s
    process = st.process
    if process == "auto":
        if lt_src != "guessed from the data" or not osc.oscillating:
            process = "integrating" if lt in looptype.INTEGRATING else "self-regulating"
        else:
            tau = linear_time_constant(op_w, pv_w, dt, period)
            process = "integrating" if tau > st.integrating_ratio * period else "self-regulating"
    integrating = process == "integrating"
    if lt_src == "guessed from the data" and integrating:
        lt = "level"  # the identified time constant overrules the correlation guess
    quant = {"quantised", "compressed or quantised"} & set(q.flags)
    pv_step = q.pv_step if quant else 0.0  # the recorded PV step, when it is quantised
    # the evidence without a limit cycle was fitted on records of 1-60 s: a faster record (the
    # rig's 0.2 s) is read as block means at the fitted sample time
    k_e = fitted_block(dt, pv_w.size)
    sp_e, pv_e, op_e = (block_means(x, k_e) for x in (sp_w, pv_w, op_w))
    dt_e, pv_step_e = dt * k_e, pv_step / k_e  # a mean of k quantised samples moves by step/k
    proxy = stem_proxy(pv_e, op_e, dt_e, integrating, pv_step_e)
    kano_ok = lt in ("flow", "pressure")
    kano = kano_test(
        proxy,
        kano_ok,
        "flow/pressure loop: the PV stands for the stem (Kano's case)"
        if kano_ok
        else f"{lt} loop: read on the {proxy.kind} (our extension, weaker)",
    )
    episodes = episode_test(proxy, dt_e)
    shape = yamashita_test(proxy)
    slopes = slope_test(proxy, sp_e)
    # the level's slope kinks (slips read on the PV itself), integrating loops only
    kinks = kink_test(pv_e, op_e, dt_e, pv_step_e, proxy.gain, proxy.lag) if integrating else None
    # a dead band in front of a linear model of the process (reads through lags and loads)
    hgrid = hammerstein_test(pv_e, op_e, dt_e, integrating)
    hr = cf = cf_other = bc = None
    votes: list[Vote] = []
    if osc.oscillating:
        hr = horch_test(op_w, pv_w, dt, period, integrating)
        main, other = (pv_w, "pv"), (op_w, "op")
        if not integrating:
            main, other = other, main
        cf = curve_fit_test(main[0], dt, period, main[1])
        cf_other = curve_fit_test(other[0], dt, period, other[1])
        bc = bicoherence_test(err, op_w, pv_w, dt, period, osc.oscillating)
        votes = [
            Vote("horch", hr.decision, f"dphi = {hr.dphi:.2f} rad"),
            Vote("curve_fit", cf.decision, f"SI({cf.signal}) = {cf.stiction_index:.2f}"),
            Vote(
                "bicoherence",
                bc.decision,
                f"NGI = {bc.ngi:.4f}, NLI = {bc.nli:.3f}, even/odd harmonics "
                f"{bc.even_odd_ratio:.3f}",
            ),
        ]
    feats = features(
        episodes.travel_share,
        episodes.per_hour,
        kano.rho,
        shape.rho,
        osc.oscillating,
        None if cf is None else cf.stiction_index,
        None if hr is None else hr.decision,
        None if bc is None else bc.decision,
        slopes.slope_ratio,
        slopes.jump_share,
        None if kinks is None else kinks.consistency,
        None if kinks is None else kinks.travel_share,
        hgrid.reduction,
        hgrid.lr,
        () if integrating else hgrid.relative,  # self-regulating loops only (verdict.features)
        () if integrating else hgrid.linear_share,
    )
    cls = loop_class(lt, lt_src)
    index = stiction_index(feats, cls)
    decisions = method_decisions(feats, votes)
    lc_decide = limit_cycle_decides(
        osc.oscillating,
        osc.period_s / dt if osc.oscillating else 0.0,
        osc.cycles,
        integrating,
        lt_src == "guessed from the data",
    )
    verdict, reason = decide(index, decisions, osc.oscillating, votes if lc_decide else None, cls)
    ident = None
    if st.quantify and (osc.oscillating or episodes.episodes >= st.min_episodes_to_quantify):
        # the identification needs a time scale: the oscillation period, or the mean spacing
        # of the stick-slip episodes
        scale = period if osc.oscillating else pv_w.size * dt / max(1, episodes.episodes)
        ident = identify(op_w, pv_w, dt, scale, st.identify)
        ident.start += q.window[0]
    return Diagnosis(
        verdict, reason, dt, pv_a.size, process, osc, op_osc, hr, cf, cf_other, bc, ident,
        votes, index, lt, lt_src, q, kano, episodes, shape, proxy, feats, decisions,
        slopes, hgrid, dt_e,
    )  # fmt: skip


__all__ = [
    "VERDICTS",
    "Diagnosis",
    "DiagnosisInputError",
    "DiagnosisSettings",
    "IdentifySettings",
    "LoopType",
    "ProcessType",
    "QualitySettings",
    "diagnose",
]
