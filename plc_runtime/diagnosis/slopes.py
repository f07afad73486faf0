"""Two more methods that need no limit cycle, read on the stem proxy of :mod:`.stem`.

* **Slope ratio** (after Damarla, Sun, Xu, Shah & Huang, linear-regression slope test, Ind. Eng.
  Chem. Res. 61:502, 2022; *our formulation*, the paper's exact statistic was not available to
  us): a healthy valve passes every OP change on to the proxy, so the regression slope of proxy
  changes on OP changes is the same over one sample and over many; a sticky valve swallows the
  small per-sample OP steps (the stem stands still) and passes the accumulated travel on at the
  slip, so the one-sample slope *between slips* is much smaller than the long-span one.
  Statistic: ``slope_ratio = b(1) / b(L)``, ``b(s)`` = least-squares slope through the origin of
  ``z(k+s) - z(k)`` on ``OP(k+s-1) - OP(k-1)`` (OP(k-1) against the proxy at k, Damarla's
  alignment; it also keeps the measurement noise that the controller feeds back into OP(k) out
  of the regressor), ``L`` the stem proxy's gain span, ``b(1)`` without the jump samples of the
  jump share below (over a ramp of constant OP steps the slips alone would restore the
  one-sample slope). Clipped to [-1, 2]; 1 when healthy
  (minus what process lag removes), near 0 when the valve sticks.
* **Jump share** (our reading of Damarla et al.'s OP(k-1)-dPV(k) "sigmoid" view, AdCONIP 2022):
  there the sticky loop's dPV stays in a flat band around 0 and leaves it in jumps. Statistic:
  the share of the proxy's one-sample change energy ``sum dz^2`` carried by samples with
  ``|dz|`` beyond 4 robust standard deviations (MAD of dz) and 2 proxy bands, away from
  set-point steps and the window's first ``L`` samples (a return from manual mode). Gaussian
  noise and smooth load responses give about 0; slips give a large share.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..strict_json import finite_or_none
from .signals import Array
from .stem import StemProxy

JUMP_SIGMAS = 4.0


@dataclass(frozen=True)
class SlopeResult:
    slope_ratio: float
    short_slope: float
    long_slope: float
    jump_share: float
    span: int
    source: str = (
        "after Damarla et al. (2022), Ind. Eng. Chem. Res. 61:502 and AdCONIP 2022 "
        "(our formulation)"
    )

    def as_dict(self) -> dict[str, Any]:
        return {
            "slope_ratio": finite_or_none(self.slope_ratio),
            "short_slope": finite_or_none(self.short_slope),
            "long_slope": finite_or_none(self.long_slope),
            "jump_share": finite_or_none(self.jump_share),
            "span": self.span,
            "source": self.source,
        }


def _slope(z: Array, u: Array, s: int, limit: float = np.inf) -> float:
    """``z(k+s) - z(k)`` on ``OP(k+s-1) - OP(k-1)``, k = 1 .. n-s-1, samples whose proxy change
    exceeds ``limit`` left out."""
    dz = z[s + 1 :] - z[1:-s]
    du = u[s:-1] - u[: -s - 1]
    keep = np.abs(dz) <= limit
    dz, du = dz[keep], du[keep]
    den = float(du @ du)
    return float(dz @ du) / den if den > 0 else float("nan")


def _jump_limit(d: Array, tol: float) -> float:
    sigma = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    # a quantised or compressed proxy has sigma 0: its steps of one band are not jumps
    return max(JUMP_SIGMAS * sigma, 2.0 * tol)


def slope_test(p: StemProxy, sp: Array | None = None) -> SlopeResult:
    """Slope ratio and jump share of the proxy ``p`` (see the module docstring); ``sp`` (same
    length as the record the proxy came from, optional) masks set-point steps."""
    z, u = p.z, p.op
    n = z.size
    span = max(5, min(n // 20, 50))
    if n < 3 * span:
        nan = float("nan")
        return SlopeResult(nan, nan, nan, nan, span)
    dz = np.diff(z)
    keep = np.ones(dz.size, dtype=bool)
    # the window often starts at a mode change or a gap: the loop's return to its set-point is
    # not a slip either
    keep[:span] = False
    if sp is not None and sp.size >= n + p.lag:
        s = sp[p.lag : p.lag + n]
        steps = np.flatnonzero(np.abs(np.diff(s)) > 0)
        for k in steps.tolist():  # the PV's answer to a set-point step is not a slip
            keep[max(0, k - 1) : k + span] = False
    d = dz[keep]
    limit = _jump_limit(d if d.size >= span else dz, p.tol)
    b1 = _slope(z, u, 1, limit)
    bl = _slope(z, u, span)
    ratio = b1 / bl if np.isfinite(b1) and np.isfinite(bl) and bl != 0 else float("nan")
    if np.isfinite(ratio):
        ratio = float(np.clip(ratio, -1.0, 2.0))
    if d.size < span:
        return SlopeResult(ratio, b1, bl, float("nan"), span)
    energy = float(d @ d)
    big = np.abs(d) > limit
    share = float(d[big] @ d[big]) / energy if energy > 0 else 0.0
    return SlopeResult(ratio, b1, bl, share, span)
