"""The stem proxy the no-limit-cycle methods read, and the flat intervals they share.

What moves when the valve moves: in a flow or pressure loop (self-regulating, fast) the PV
itself follows the stem; in a level loop (integrating) the PV's *slope* is proportional to
inflow minus outflow, so it is the slope that stands still while the valve sticks; in a lagging
loop (temperature, analyser) the PV is a delayed, filtered view of the stem. The proxy ``z`` is
the PV (self-regulating; a 5-sample running median of it, which keeps a slip's edge and
shrinks white noise to 0.536 of its std) or its local least-squares slope over
``SLOPE_WINDOW`` samples (integrating: constant while the valve sticks, since the inflow is).

From the data alone (our choices, justified in docs/diagnosis.md):

* the *band* ``tol``: what counts as "z did not move": 3 noise standard deviations of ``z``
  (MAD of the PV's second difference, x 0.536 after the median), at least one recorded PV step
  (quantisation or compression); for the slope, 3 x the PV noise (or a quantisation step's
  uniform noise, ``step / sqrt(12)``) x the slope estimator's noise gain
  ``sqrt(12 / (w (w^2 - 1)))`` / dt. (Until issue 23's third round the slope came from a
  6-sample low-pass and its band from the MAD of the smoothed slope's own second difference,
  which the smoothing had shrunk: the band was too narrow for any flat interval);
* the *lag*: the delay (samples) at which low-passed OP changes best explain z changes
  (cross-correlation of the first differences, 0 .. a quarter of the window);
* the *gain* ``g``: z change per % of OP change at that lag, a least-squares fit of changes over
  ``span`` samples (long enough that a sticky valve has moved on average);
* the *flat intervals*: the record cut greedily into maximal runs where z stays inside a band
  of width ``2 tol``; each with the OP travel over the same run shifted by the lag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import filters
from .signals import Array, detrend, lowpass, noise_std, pv_noise

MEDIAN_SAMPLES = 5
# samples of the level's local slope (integrating loops); 11 and 41 did worse on the train
# split (out of fold, dcs10 level 29 and 27 % detected against 43 %; docs/diagnosis.md)
SLOPE_WINDOW = 21
MEDIAN_NOISE = 0.536  # std of a 5-sample running median of unit white Gaussian noise (measured)


@dataclass(frozen=True)
class StemProxy:
    z: Array  # the stem proxy (PV, or PV slope per second)
    op: Array  # OP shifted by the lag, same length as z
    kind: str  # "pv" | "pv slope"
    tol: float  # half-width of the "not moving" band of z
    gain: float  # z per % OP (signed)
    lag: int  # samples
    starts: NDArray[np.intp]  # flat intervals [start, stop) of z
    stops: NDArray[np.intp]

    op_noise: float  # per-sample OP noise std (MAD of the second difference)

    def travel(self) -> Array:
        """Per flat interval: the OP's net travel over it (%)."""
        return np.asarray(np.abs(self.op[self.stops - 1] - self.op[self.starts]), dtype=np.float64)

    def expected_move(self) -> Array:
        """Per flat interval: |g| x OP travel, in band widths (2 tol): how far a healthy valve
        would have moved the proxy."""
        return np.asarray(abs(self.gain) * self.travel() / (2.0 * self.tol), dtype=np.float64)

    def ramp_score(self) -> Array:
        """Per flat interval: net OP travel over what OP noise alone would give (a random walk
        of ``op_noise`` per sample over the interval: ``3 op_noise sqrt(L)``)."""
        length = (self.stops - self.starts).astype(np.float64)
        noise = 3.0 * max(self.op_noise, 1e-9) * np.sqrt(length)
        return np.asarray(self.travel() / noise, dtype=np.float64)


def local_slope(x: Array, w: int) -> Array:
    """Least-squares slope (per sample) of ``x`` over ``w`` (odd) samples centred on each sample,
    the edge samples repeated beyond the ends (a Savitzky-Golay first derivative, order 1)."""
    half = w // 2
    t = np.arange(-half, half + 1, dtype=np.float64)
    kernel = t / float(t @ t)
    pad = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.asarray(np.convolve(pad, kernel[::-1], mode="valid"), dtype=np.float64)


def slope_noise_gain(w: int) -> float:
    """Std of :func:`local_slope` of unit white noise: ``sqrt(12 / (w (w^2 - 1)))``."""
    return float(np.sqrt(12.0 / (w * (w * w - 1.0))))


def flat_intervals(z: Array, tol: float) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Greedy maximal runs where max(z) - min(z) <= 2 tol (pure Python over the samples)."""
    starts: list[int] = []
    stops: list[int] = []
    n = z.size
    i = 0
    width = 2.0 * tol
    zl = z.tolist()
    while i < n:
        lo = hi = zl[i]
        j = i + 1
        while j < n:
            v = zl[j]
            nlo, nhi = min(lo, v), max(hi, v)
            if nhi - nlo > width:
                break
            lo, hi = nlo, nhi
            j += 1
        starts.append(i)
        stops.append(j)
        i = j
    return np.asarray(starts, dtype=np.intp), np.asarray(stops, dtype=np.intp)


def _lag_and_gain(z: Array, op: Array, dt: float, span: int) -> tuple[int, float]:
    n = z.size
    dz = np.diff(lowpass(z, dt, 4.0 * dt))
    du = np.diff(lowpass(op, dt, 4.0 * dt))
    max_lag = max(1, min(n // 4, 200))
    su, sz = float(du.std()), float(dz.std())
    if su <= 0 or sz <= 0:
        return 0, 0.0
    best, lag = -1.0, 0
    for k in range(max_lag + 1):
        c = float(np.dot(du[: du.size - k], dz[k:])) / ((du.size - k) * su * sz)
        if abs(c) > best:
            best, lag = abs(c), k
    u = op[: n - lag] if lag else op
    y = z[lag:]
    # magnitude: ratio of the detrended spreads (a regression is biased in closed loop, where
    # the controller moves OP against loads that move PV); sign: of the correlation at the lag
    su_l = float(np.std(detrend(lowpass(u, dt, 4.0 * dt))))
    sy_l = float(np.std(detrend(lowpass(y, dt, 4.0 * dt))))
    a = u[span:] - u[:-span]
    b = y[span:] - y[:-span]
    sign = 1.0 if float(a @ b) >= 0 else -1.0
    return lag, sign * sy_l / su_l if su_l > 0 else 0.0


def stem_proxy(pv: Array, op: Array, dt: float, integrating: bool, pv_step: float) -> StemProxy:
    """Build the proxy, its band, lag, gain and flat intervals (see the module docstring)."""
    if integrating:
        w = min(SLOPE_WINDOW, pv.size // 4 * 2 + 1)
        z = local_slope(pv, w) / dt
        # the slope's noise follows from the PV's (white, or uniform over a quantisation step)
        sigma = pv_noise(pv, pv_step)
        tol = max(3.0 * sigma * slope_noise_gain(w) / dt, 1e-12)
        kind = "pv slope"
    else:
        # a running median keeps the slips' edges and shrinks white noise (std x MEDIAN_NOISE):
        # a band of 3 raw noise sigmas hid stuck intervals in noisy flow loops
        z = filters.running_median(pv, MEDIAN_SAMPLES)
        tol = max(3.0 * MEDIAN_NOISE * noise_std(pv), 1.01 * pv_step, 1e-12)
        kind = "pv"
    span = max(5, min(z.size // 20, 50))
    lag, gain = _lag_and_gain(z, op, dt, span)
    zz = z[lag:] if lag else z
    uu = op[: op.size - lag] if lag else op
    starts, stops = flat_intervals(zz, tol)
    return StemProxy(zz, uu, kind, float(tol), gain, lag, starts, stops, noise_std(uu))
