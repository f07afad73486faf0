"""Hammerstein grid test: does a dead band in front of a linear model explain the PV better?

After Srinivasan, Rengaswamy, Narasimhan & Miller (2005), "Control loop performance assessment.
2. Hammerstein model approach for stiction diagnosis", Ind. Eng. Chem. Res. 44:6719: the
recorded OP drives a stiction block, whose output (the stem estimate) drives a linear model of
the process; the stiction parameter is searched on a grid, the linear part fitted by least
squares for every grid point, and a band clearly better than none says stiction. The paper's
exact statistic and model orders were not available to us: what follows is **our
formulation**.

* Stiction block: a one-parameter dead band (backlash) of width ``d`` (OP units, % of span):
  the stem stays until the OP is more than ``d/2`` away, then follows it at ``d/2``. ``d = 0``
  is the linear model. The grid is 0 plus ``N_BANDS`` bands spaced geometrically from 0.1 %
  of the OP's recorded range to the whole range. (He et al.'s two-parameter block, Kano's
  S and J, with J/S in {0.5, 1} added to the grid, was tried: no gain, 3x the time;
  :data:`J_SHARES` keeps it reachable.)
* Linear part: an ARX model, ``A(q) y(k) = B(q) x(k - delay) + c``, ``NA`` AR terms (so slow
  loads and the loop's own oscillation go into the model, not into the band), ``NB`` input
  terms, an offset; ``y`` is the PV (self-regulating) or its first difference (integrating:
  the level's rate of change is what the stem sets). The input delay is searched on a grid
  (1 .. a quarter of the window, geometric, ``N_DELAYS``) for every band, the best kept.
  Least squares: the AR lags and the offset are common to every candidate, so they are
  projected out once and each candidate costs an ``NB x NB`` solve (batched).
* Rates: the fit is made at the recorded rate and at half of it (``RATES``: the PV's every
  second sample, the stems' block means), because a one-step-ahead error at a rate fast
  against the process is mostly noise and AR part; the evidence is the mean over the rates.
* Evidence: ``reduction = 1 - SSE_best / SSE_linear`` (SSE_linear: ``d = 0`` at its own best
  delay), averaged over the rates; ``lr = n ln(SSE_linear / SSE_best)`` at the recorded rate,
  the likelihood ratio for white Gaussian residuals (about chi-squared with 1 degree of
  freedom under a linear loop; the grid search makes it a little larger). The band is the
  one of the rate with the larger reduction, in OP units and as a share of the OP's range.
* Relative reduction (issue 23's seventh round), at the recorded rate and decimated by 2 and 4
  (``REL_RATES``): ``(SSE_linear - SSE_best) / (SSE_ar - SSE_best + REL_DOF SSE_ar / n)``,
  where ``SSE_ar`` is the fit with no input at all (AR terms and offset): the share of what
  the OP explains beyond the PV's own past that the band adds. The plain reduction divides by
  the whole one-step error, mostly noise and AR part, so a band that explains most of the
  input's part still reads small. ``REL_DOF / n`` (the SSE share 20 parameters take from
  noise) keeps a loop whose OP explains little from reading 1 on a fit to noise, and the
  bands stop at ``REL_MAX_BAND_SHARE`` of the OP's range (a wider one leaves a stem that moves
  once or twice: a step in time that fits set-point moves). Each rate is its own feature, so
  the verdict's fit picks the rate per loop class (a fast flow loop at 10 s reads best at the
  recorded rate, a lagging analyser decimated).
* Linear share, at the same rates: ``1 - SSE_linear / SSE_ar``, what the linear OP model
  explains of the AR residual; a sticky valve's OP explains less (the verdict reads the mean
  over the rates).

Equation-error bias: in closed loop the OP carries the PV's noise, so the input delay starts
at one sample (the OP at k is computed from the PV at k); the AR terms make the load part of
the noise model, which an ARX only approximates. Measured on the train families
(``python -m sim_rig.hgrid_study``): healthy loops with a sinusoidal load or an over-tuned
controller score like the other healthy ones. Pure numpy (einsum, no BLAS matmul: OpenBLAS's
threads cost 10x under load on these sizes), no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..strict_json import finite_or_none
from .signals import Array, block_means

NA = 6  # AR terms
NB = 4  # input terms
N_BANDS = 24  # bands on the grid besides 0
N_DELAYS = 8  # input delays on the grid (at most)
J_SHARES = (0.0,)  # slip jump J over band S on the grid (0: the dead band alone)
RATES = (1, 2)  # decimation factors of the fits averaged
REL_RATES = (1, 2, 4)  # decimation factors of the relative reductions (one feature each)
REL_DOF = 20.0  # the denominator gains the SSE share of REL_DOF parameters fitted to noise
# the relative reduction's bands: a band wider than half the OP's recorded range leaves a stem
# that moves once or twice, a step in time that fits set-point moves and loads, not a band
REL_MAX_BAND_SHARE = 0.5
MIN_SAMPLES = 60
# the test reads the last MAX_SAMPLES of a longer window: the longest windows its weights were
# fitted on (1440), and lr = n ln(...) grows with n under any model mismatch; it also bounds
# the time (10^5 samples took 7 s)
MAX_SAMPLES = 1440


@dataclass(frozen=True)
class HGridResult:
    reduction: float  # mean over RATES of 1 - SSE_best / SSE_linear, in [0, 1]; NaN undefined
    reductions: tuple[float, ...]  # per rate
    # per REL_RATES: the share of the input-explained error the band adds (NaN: too short)
    relative: tuple[float, ...]
    # per REL_RATES: 1 - SSE_linear / SSE_ar, the share of the AR residual the linear OP explains
    linear_share: tuple[float, ...]
    lr: float  # n ln(SSE_linear / SSE_best) at the recorded rate
    band: float  # d of the best band (OP units); 0 when no band helps
    band_share: float  # band / the OP's recorded range
    jump: float  # J of the best candidate (OP units): the slip beyond the dead band
    delay: int  # input delay of the best band's model (samples at its rate)
    rate: int  # the decimation factor the band comes from
    n: int  # residuals at the recorded rate
    kind: str  # "pv" | "pv difference"
    source: str = (
        "after Srinivasan, Rengaswamy, Narasimhan & Miller (2005), Ind. Eng. Chem. Res. "
        "44:6719 (our formulation)"
    )

    def as_dict(self) -> dict[str, Any]:
        return {
            "reduction": finite_or_none(self.reduction),
            "reductions": [finite_or_none(v) for v in self.reductions],
            "relative": [finite_or_none(v) for v in self.relative],
            "linear_share": [finite_or_none(v) for v in self.linear_share],
            "relative_rates": list(REL_RATES),
            "lr": finite_or_none(self.lr),
            "band": finite_or_none(self.band),
            "band_share": finite_or_none(self.band_share),
            "jump": finite_or_none(self.jump),
            "delay": self.delay,
            "rate": self.rate,
            "n": self.n,
            "kind": self.kind,
            "source": self.source,
        }


def band_grid(op: Array) -> Array:
    """0 and ``N_BANDS`` geometric bands from 0.1 % of the OP's range to the range."""
    span = float(np.ptp(op))
    if span <= 0.0:
        return np.zeros(1)
    return np.concatenate([[0.0], span * np.geomspace(1e-3, 1.0, N_BANDS)])


def delay_grid(n: int) -> list[int]:
    """Input delays tried (samples): 1, 2, 3, ... geometric up to a quarter of the window."""
    top = max(1, min(n // 4, 60))
    g = np.unique(np.round(np.geomspace(1.0, top, N_DELAYS)).astype(int))
    return [int(v) for v in g]


def stick_slip(u: Array, fs: Array, fd: Array) -> Array:
    """Stem estimates (len(u) x len(fs)) through He, Wang, Pottmann & Qin's (2007) two-parameter
    block: the stem stays until the OP is more than ``fs`` away, then moves to ``fd`` short of
    it; ``fd = fs`` is a dead band of width ``2 fs``, ``fd = 0`` a full slip. In Kano's terms
    ``S = fs + fd``, ``J = fs - fd``. The stem starts at ``u[0]``. The recursion of the
    runtime's block (:func:`plc_runtime.blocks.stiction.he_step`, no seating) vectorised over
    the candidates: that block runs one valve at a time in Python, 14x slower here, and checks
    bands of a 0-100 % valve; ``tests/test_diagnosis_hgrid.py`` holds the two equal."""
    fs = np.asarray(fs, dtype=np.float64)
    fd = np.asarray(fd, dtype=np.float64)
    x = np.empty((u.size, fs.size))
    s = np.full(fs.size, u[0])
    for k in range(u.size):
        e = u[k] - s
        move = np.abs(e) > fs
        s = np.where(move, u[k] - np.copysign(fd, e), s)
        x[k] = s
    return x


def decimate(y: Array, x: Array, factor: int, summed: bool) -> tuple[Array, Array]:
    """Every ``factor``-th sample of ``y`` (the sum over the block when ``y`` is a difference)
    and the block means of the stems (``factor`` 1: the samples themselves)."""
    m = (y.size // factor) * factor
    yb = y[:m].reshape(-1, factor)
    yd = yb.sum(axis=1) if summed else yb[:, -1]
    return np.asarray(yd, dtype=np.float64), block_means(x, factor)


def _undefined(kind: str) -> HGridResult:
    nan = float("nan")
    per_rate = (nan,) * len(REL_RATES)
    return HGridResult(nan, (), per_rate, per_rate, nan, nan, nan, nan, 0, 1, 0, kind)


def orthonormal(z: Array) -> Array:
    """An orthonormal basis of the columns of ``z`` (n x p, p small) by CholeskyQR2, in einsum
    (no BLAS call: OpenBLAS threads on these sizes cost 10x under load)."""
    q = z
    for _ in range(2):
        c = np.einsum("ni,nj->ij", q, q)
        c += 1e-12 * np.trace(c) * np.eye(c.shape[0])
        inv = np.linalg.inv(np.linalg.cholesky(c))
        q = np.einsum("nj,ij->ni", q, inv)
    return np.asarray(q, dtype=np.float64)


def grid_sse(y: Array, x: Array, delays: list[int]) -> tuple[Array, float]:
    """SSE (len(delays) x candidates) of ``y(k) = sum a_i y(k-i) + sum b_j x(k-d-j) + c`` by
    least squares, ``x`` one column per candidate stem; ``y`` and ``x`` aligned in time. The AR
    lags and the offset are common: projected out once; per candidate an NB x NB solve. Also
    the SSE of the AR terms and offset alone (no input)."""
    n = y.size
    m = max(NA, max(delays) + NB - 1)
    t = np.arange(m, n)
    q = orthonormal(np.column_stack([y[t - i] for i in range(1, NA + 1)] + [np.ones(t.size)]))
    r = y[t] - np.einsum("np,p->n", q, np.einsum("np,n->p", q, y[t]))
    rr = float(r @ r)
    out = np.empty((len(delays), x.shape[1]))
    for i, d in enumerate(delays):
        xs = np.stack([x[t - d - j] for j in range(NB)], axis=2)  # (n, K, NB)
        xs -= np.einsum("np,pkb->nkb", q, np.einsum("np,nkb->pkb", q, xs))
        g = np.einsum("nka,nkb->kab", xs, xs)
        h = np.einsum("nka,n->ka", xs, r)
        g += (1e-12 * np.trace(g, axis1=1, axis2=2) + 1e-300)[:, None, None] * np.eye(NB)
        sol = np.linalg.solve(g, h[:, :, None])[:, :, 0]
        out[i] = rr - np.einsum("ka,ka->k", h, sol)
    return np.maximum(out, 0.0), rr


@dataclass(frozen=True)
class _Fit:
    reduction: float
    relative: float  # (SSE_linear - SSE_best) / (SSE_ar - SSE_best + REL_DOF SSE_ar / n)
    linear_share: float  # 1 - SSE_linear / SSE_ar
    lr: float
    j: int  # best candidate (0: linear)
    delay: int
    n: int


def _fit(y: Array, x: Array, rel_candidates: int) -> _Fit | None:
    """The grid's fit at one rate; the relative reduction reads the first ``rel_candidates``
    columns (the linear one and the bands up to :data:`REL_MAX_BAND_SHARE`)."""
    delays = delay_grid(y.size)
    sse, sse_ar = grid_sse(y, x, delays)
    per_band = sse.min(axis=0)
    j = 1 + int(np.argmin(per_band[1:]))
    n = y.size - max(NA, max(delays) + NB - 1)
    lin, best = float(per_band[0]), float(per_band[j])
    if not lin > 0.0:
        return None
    if best >= lin:
        j, best = 0, lin
    lr = n * float(np.log(lin / max(best, 1e-300 * lin)))
    best_rel = min(float(per_band[:rel_candidates].min()), lin)
    relative = (lin - best_rel) / max(sse_ar - best_rel + REL_DOF * sse_ar / n, 1e-300)
    linear_share = 1.0 - lin / sse_ar if sse_ar > 0.0 else float("nan")
    delay = delays[int(sse[:, j].argmin())]
    return _Fit(1.0 - best / lin, relative, linear_share, lr, j, delay, n)


def hammerstein_test(pv: Array, op: Array, dt: float, integrating: bool) -> HGridResult:
    """The Hammerstein grid test on a gap-free automatic window (``dt`` is not needed by the
    discrete model; kept for the diagnosis' common signature). The PV's quantisation is not
    read: a guard that declined when the quantiser's variance exceeded a quarter of the linear
    residual zeroed the evidence of 22 % of the train level loops and cost 12 points of
    out-of-fold level detection, so it was dropped (docs/diagnosis.md, fifth round: a coarsely
    quantised, noise-free healthy PV can read as a band). Windows longer than
    :data:`MAX_SAMPLES` are read over their last ``MAX_SAMPLES``."""
    del dt
    pv = np.asarray(pv, dtype=np.float64)[-MAX_SAMPLES:]
    op = np.asarray(op, dtype=np.float64)[-MAX_SAMPLES:]
    kind = "pv difference" if integrating else "pv"
    if pv.size < MIN_SAMPLES * max(RATES) or pv.size != op.size:
        return _undefined(kind)
    grid = band_grid(op)
    if grid.size == 1 or np.ptp(pv) <= 0.0:
        return _undefined(kind)
    bands = np.concatenate([[0.0]] + [grid[1:]] * len(J_SHARES))
    jumps = np.concatenate([[0.0]] + [share * grid[1:] for share in J_SHARES])
    stems = stick_slip(op, 0.5 * (bands + jumps), 0.5 * (bands - jumps))
    scale = float(np.std(pv)) or 1.0
    if integrating:
        y, x = np.diff(pv) / scale, stems[1:]
    else:
        y, x = (pv - float(np.mean(pv))) / scale, stems  # centred: the offset column is free
    x = (x - float(np.mean(op))) / float(np.std(op))
    rel_candidates = 1 + int(np.sum(bands[1:] <= REL_MAX_BAND_SHARE * grid[-1]))
    at: dict[int, _Fit | None] = {}
    for rate in sorted(set(RATES) | set(REL_RATES)):
        if rate in RATES or y.size >= MIN_SAMPLES * rate:
            at[rate] = _fit(*decimate(y, x, rate, integrating), rel_candidates)
    fits = [f for rate in RATES if (f := at[rate]) is not None]
    if len(fits) < len(RATES):
        return _undefined(kind)
    per_rate = [at.get(rate) for rate in REL_RATES]  # None: too short at that rate
    nan = float("nan")
    relative = tuple(nan if g is None else g.relative for g in per_rate)
    linear_share = tuple(nan if g is None else g.linear_share for g in per_rate)
    top = max(range(len(fits)), key=lambda i: fits[i].reduction)
    f = fits[top]
    return HGridResult(
        reduction=float(np.mean([g.reduction for g in fits])),
        reductions=tuple(g.reduction for g in fits),
        relative=relative,
        linear_share=linear_share,
        lr=fits[0].lr,
        band=float(bands[f.j]),
        band_share=float(bands[f.j] / grid[-1]),
        jump=float(jumps[f.j]),
        delay=f.delay,
        rate=RATES[top],
        n=fits[0].n,
        kind=kind,
    )
