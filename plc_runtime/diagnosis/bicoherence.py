"""Bicoherence nonlinearity test with PV-OP ellipse fitting (Choudhury, Shah & Thornhill).

Sources: M.A.A.S. Choudhury, S.L. Shah, N.F. Thornhill, "Diagnosis of poor control-loop
performance using higher-order statistics", Automatica 40 (2004) 1719-1728 (NGI, NLI);
M.A.A.S. Choudhury, N.F. Thornhill, S.L. Shah, "Modelling valve stiction", Control Eng.
Practice 13 (2005) 641-658, and the book *Diagnosis of Process Nonlinearities and Valve Stiction*
(Springer 2008) (quantification of "apparent stiction" by an ellipse fitted to the filtered
PV-OP plot).

A linear loop driven by Gaussian noise, or by a sinusoid, has no quadratic phase coupling; a
stiction limit cycle has strongly coupled harmonics. The squared bicoherence

    b2(f1, f2) = |E[X(f1) X(f2) X*(f1+f2)]|^2 / (E[|X(f1) X(f2)|^2] E[|X(f1+f2)|^2] + eps)

is estimated by averaging K Hann-windowed, 50 %-overlapping segments of the (decimated) control
error, over the principal domain. Under the Gaussian hypothesis 2K b2 is chi-square with 2 degrees
of freedom, so b2 is significant above ``c = chi2_{0.95}(2) / (2K)``. Indices (Choudhury 2004, as
we recall them):

    NGI = mean(significant b2) - c         non-Gaussian if NGI > 0.001
    NLI = |max b2 - (robust mean b2 + 2 robust std b2)|   nonlinear if NLI > 0.01

(robust: the top and bottom 10 % of values removed). Correction of ours: under the Gaussian
hypothesis b2 is about exponential with mean 1/K, so the mean of the L values above ``c`` is
``c + 1/K`` on average, which exceeds 0.001 for any realistic K (white noise would be
"non-Gaussian"). We therefore subtract that null mean and its 95 % margin as well,
``NGI = mean(significant b2) - c - (1/K)(1 + 1.645/sqrt(L))``, which makes NGI <= 0 for
Gaussian data in 95 % of windows, and keep the published 0.001 threshold on the result.
``eps`` in the denominator (Choudhury's device against spurious coupling at frequencies without
power) is a fraction ``1e-3`` of the largest denominator here. Since ``b2 <= 1``, with 4 segments
or fewer (the 95 % level ``c >= 0.75`` and the null mean ``>= 0.25``) NGI cannot exceed 0.001
whatever the data: such a record is ``undecided``, not linear (:func:`max_ngi`, ours; until the
fourth round it was reported as "no stiction", on most DCS-shaped oscillating loops: 720
samples decimated to about 21 a period leave 2-4 segments for periods of 60-240 samples).

If the loop is nonlinear and oscillating, stiction is the likely cause (Choudhury's decision
flow); the apparent stiction is then the width, along the OP axis through the centre, of an
ellipse fitted (direct least-squares conic fit, Fitzgibbon et al. 1999) to PV versus OP after a
band-pass around the oscillation. A linear loop oscillating from an external sinusoid also
traces an ellipse, which is why the ellipse is only read after the nonlinearity test.

Blind spot (a property of the bispectrum, not of the implementation): a half-wave symmetric
oscillation has odd harmonics only, and with no component at f1 + f2 there is no quadratic phase
coupling to see, so a symmetric stiction cycle (pure dead band, S = J) can look "linear". We
therefore measure the even-to-odd harmonic amplitude ratio of the error; when it is below
``SYMMETRY_THRESHOLD`` (ours) a "linear" result is reported as ``undecided`` instead of
``no stiction``. A detected nonlinearity is never downgraded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from . import filters
from .signals import Array, bandpass, detrend

NGI_THRESHOLD = 0.001
NLI_THRESHOLD = 0.01
NFFT = 64
SYMMETRY_THRESHOLD = 0.1  # even/odd harmonic amplitude ratio below which the test is blind


@dataclass(frozen=True)
class BicoherenceResult:
    decision: str  # "stiction" | "no stiction" | "undecided"
    ngi: float
    nli: float
    segments: int
    decimation: int
    even_odd_ratio: float  # even/odd harmonic amplitude ratio of the error
    apparent_stiction_pct: float  # ellipse width along OP (nan if not fitted)
    ellipse: tuple[float, float, float, float, float] | None  # (x0, y0, a, b, angle)
    source: str = "Choudhury, Shah & Thornhill (2004), Automatica 40:1719; (2008) Springer"
    threshold: str = "NGI > 0.001 and NLI > 0.01: nonlinear (stiction if oscillating)"

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ellipse"] = list(self.ellipse) if self.ellipse is not None else None
        return d


def squared_bicoherence(x: Array, nfft: int = NFFT) -> tuple[Array, int]:
    """Squared bicoherence over the principal domain (nan outside it) and the segment count."""
    x = detrend(x)
    step = nfft // 2
    k = (x.size - nfft) // step + 1
    if k < 2:
        raise ValueError("signal too short for the bicoherence")
    win = filters.hann(nfft)
    segs = np.stack([x[i * step : i * step + nfft] for i in range(k)])
    segs = (segs - segs.mean(axis=1, keepdims=True)) * win
    spec = np.fft.fft(segs, axis=1)
    half = nfft // 2
    i1, i2 = np.meshgrid(np.arange(half), np.arange(half), indexing="ij")
    dom = (i2 >= 1) & (i2 <= i1) & (i1 + i2 < half)
    a, b = i1[dom], i2[dom]
    x1, x2, x12 = spec[:, a], spec[:, b], spec[:, a + b]
    num = np.abs(np.mean(x1 * x2 * np.conj(x12), axis=0)) ** 2
    den1 = np.mean(np.abs(x1 * x2) ** 2, axis=0)
    den2 = np.mean(np.abs(x12) ** 2, axis=0)
    den = den1 * den2
    eps = 1e-3 * den.max() if den.size and den.max() > 0 else 1.0
    out = np.full((half, half), np.nan)
    out[a, b] = num / (den + eps)
    return out, k


def _null_excess(segments: int, significant: int) -> float:
    """The Gaussian null mean of the significant values above the level, with its 95 % margin
    (ours, see the module docstring): ``(1/K)(1 + 1.645/sqrt(L))``."""
    return float((1.0 + 1.645 / np.sqrt(max(significant, 1))) / segments)


def max_ngi(segments: int, values: int) -> float:
    """The largest NGI that ``segments`` segments allow over ``values`` bifrequencies: every
    value at its bound ``b2 = 1`` (Cauchy-Schwarz; the eps of the denominator keeps it below).
    At or below :data:`NGI_THRESHOLD` the test cannot find a nonlinearity whatever the data
    hold (with the 95 % level and our null correction: 4 segments or fewer), so a "linear"
    result there is no evidence (ours)."""
    crit = filters.chi2_2dof(0.95) / (2 * segments)
    if crit >= 1.0:
        return float(-crit)  # no value can be significant: ngi_nli returns -crit
    return float(1.0 - crit - _null_excess(segments, values))


def ngi_nli(b2: Array, segments: int) -> tuple[float, float]:
    vals = b2[np.isfinite(b2)]
    crit = filters.chi2_2dof(0.95) / (2 * segments)
    sig = vals[vals > crit]
    null_excess = _null_excess(segments, sig.size)
    ngi = float(sig.mean() - crit - null_excess) if sig.size else -crit
    srt = np.sort(vals)
    cut = int(0.1 * srt.size)
    robust = srt[cut : srt.size - cut] if srt.size - 2 * cut > 2 else srt
    nli = float(abs(vals.max() - (robust.mean() + 2.0 * robust.std())))
    return ngi, nli


def fit_ellipse(
    x: Array, y: Array
) -> tuple[tuple[float, float, float, float, float], float] | None:
    """Direct least-squares ellipse fit (Fitzgibbon, Pilu & Fisher 1999, in Halir & Flusser's
    numerically stable form) to the points (x, y).

    Returns ((x0, y0, semi-axis 1, semi-axis 2, angle of axis 1 in rad), chord along x through
    the centre), or None when no ellipse fits.
    """
    mx, my = float(x.mean()), float(y.mean())
    sx, sy = float(x.std()) or 1.0, float(y.std()) or 1.0
    u, v = (x - mx) / sx, (y - my) / sy
    d1 = np.column_stack([u * u, u * v, v * v])
    d2 = np.column_stack([u, v, np.ones_like(u)])
    s1, s2, s3 = d1.T @ d1, d1.T @ d2, d2.T @ d2
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError:
        return None
    m = s1 + s2 @ t
    m = np.array([m[2] / 2.0, -m[1], m[0] / 2.0])
    _, vec = np.linalg.eig(m)
    vec = np.real(vec)
    ok = np.flatnonzero(4.0 * vec[0] * vec[2] - vec[1] ** 2 > 0)
    if ok.size == 0:
        return None
    a1 = vec[:, ok[0]]
    a, b, c = a1
    d, e, f = t @ a1
    # conic in normalised coordinates: a u^2 + b uv + c v^2 + d u + e v + f = 0
    q = np.array([[a, b / 2.0], [b / 2.0, c]])
    try:
        cu = np.linalg.solve(2.0 * q, -np.array([d, e]))
    except np.linalg.LinAlgError:
        return None
    g = -(cu @ q @ cu + d * cu[0] + e * cu[1] + f)
    # back to data coordinates: u = (x - mx)/sx, v = (y - my)/sy
    s_inv = np.diag([1.0 / sx, 1.0 / sy])
    qx = s_inv @ q @ s_inv
    lam, w = np.linalg.eigh(qx)
    if g / lam[0] <= 0 or g / lam[1] <= 0:
        return None
    x0, y0 = mx + sx * cu[0], my + sy * cu[1]
    ax = np.sqrt(g / lam)
    ang = float(np.arctan2(w[1, 0], w[0, 0]))
    width = float(2.0 * np.sqrt(g / qx[0, 0]))
    return (float(x0), float(y0), float(ax[0]), float(ax[1]), ang), width


def even_odd_ratio(x: Array, dt: float, period_s: float, harmonics: int = 6) -> float:
    """sqrt(power at harmonics 2, 4, 6 / power at 1, 3, 5) of ``x`` (Hann-windowed spectrum)."""
    x = detrend(x)
    n = x.size
    spec = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, dt)
    f0 = 1.0 / period_s
    width = max(2.0 * f[1], 0.1 * f0)

    def power(h: int) -> float:
        return float(spec[np.abs(f - h * f0) <= width].sum())

    odd = sum(power(h) for h in range(1, harmonics + 1, 2))
    even = sum(power(h) for h in range(2, harmonics + 1, 2))
    return float(np.sqrt(even / odd)) if odd > 0 else float("nan")


def bicoherence_test(
    error: Array, op: Array, pv: Array, dt: float, period_s: float, oscillating: bool
) -> BicoherenceResult:
    """NGI/NLI of the control error; ellipse width on band-passed (OP, PV) if nonlinear."""
    samples_per_period = period_s / dt
    q = max(1, int(samples_per_period // 21))  # about 21 samples per period after decimation
    x = error[::q] if q > 1 else error
    if q > 1:  # anti-alias with a zero-phase low-pass before taking every q-th sample
        b, a = filters.butter(4, 0.8 / q)
        x = filters.filtfilt(b, a, detrend(error))[::q]
    try:
        b2, k = squared_bicoherence(x)
    except ValueError:
        nan = float("nan")
        return BicoherenceResult("undecided", nan, nan, 0, q, nan, nan, None)
    ngi, nli = ngi_nli(b2, k)
    nonlinear = ngi > NGI_THRESHOLD and nli > NLI_THRESHOLD
    width = float("nan")
    ell = None
    if nonlinear and oscillating:
        u = bandpass(op, dt, period_s, 0.5, 1.5)
        y = bandpass(pv, dt, period_s, 0.5, 1.5)
        fit = fit_ellipse(u, y)
        if fit is not None:
            (x0, y0, a1, a2, ang), width = fit
            ell = (x0 + float(op.mean()), y0 + float(pv.mean()), a1, a2, ang)
    ratio = even_odd_ratio(error, dt, period_s)
    if nonlinear and oscillating:
        decision = "stiction"
    elif ratio < SYMMETRY_THRESHOLD:
        decision = "undecided"  # half-wave symmetric: the bispectrum cannot see it
    elif max_ngi(k, int(np.isfinite(b2).sum())) <= NGI_THRESHOLD:
        decision = "undecided"  # too few segments: "linear" whatever the data (max_ngi)
    else:
        decision = "no stiction"
    return BicoherenceResult(decision, ngi, nli, k, q, ratio, width, ell)
