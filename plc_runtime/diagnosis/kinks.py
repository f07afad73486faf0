"""Slope kinks of an integrating (level) loop's PV: the slips of a sticky valve, read on the PV.

Physics (ours, from the level balance): the PV's slope is proportional to the valve's flow minus
the outflow (plus the load). While the valve sticks the flow is constant, so the level is a
straight line (plus a slow load); at a slip the slope changes abruptly: a *kink*. It changes in
the direction the OP's travel since the previous slip asked for (the loop's process-gain sign,
read from the data, not assumed). A healthy valve makes the slope follow the OP continuously,
so kinks come only from fast load steps or OP steps, and their direction owes nothing to the
OP travel before them.

Method (ours; the idea of fitting straight lines and testing for a change of slope at a
breakpoint is segmented, piecewise-linear regression, e.g. Muggeo 2003, Stat. Med. 22:3055, here
with the breakpoint scanned over the record and a noise-based threshold; the sticky valve's
constant-flow intervals are Kano et al.'s 2004 stuck intervals seen on the slope, and reading the
slip against the OP travel is Damarla et al.'s 2022 OP(k-1)-dPV(k) view):

* at every sample ``k`` the slope change ``db(k)``: the coefficient ``d`` of the least-squares
  fit ``a + b t + c t^2 + d max(t, 0)`` to the PV over ``t = -w .. w`` around ``k`` (a linear
  filter of the PV). The quadratic term takes up a constant curvature: a healthy valve following
  a ramping OP bends the level smoothly, and a plain difference of the slopes either side (our
  first version) read that bend as kinks in the healthy loops, in the OP travel's direction.
  Its noise std is the PV noise (MAD of the second difference, or a quantisation step's uniform
  noise ``step / sqrt(12)``, as for the stem proxy) times the filter's norm. ``w`` =
  ``KINK_WINDOW`` (30) samples, chosen on the train split among 20, 30 and 40 (level AUCs of the
  index 0.668, 0.712, 0.687): the 21-sample slope of the stem proxy spreads a slip's kink over 21
  one-sample changes that the jump share of :mod:`.slopes` cannot see; a kink's
  signal-to-noise grows as ``w**1.5``, and a longer window merges slips.
* kinks = local maxima of ``|db|`` beyond ``KINK_SIGMAS`` (4) noise sigmas, one per ``w``
  samples either side (non-maximum suppression);
* for each kink, the OP's net travel since the previous kink (or the window's start), from
  ``w/2`` after that kink to ``w/2`` before this one, shifted by the stem proxy's lag.

Evidence:

* ``consistency`` = sum over kinks of ``sign(db * travel * gain sign)`` / (kinks + 2): +1 when
  every kink goes the way the accumulated OP travel asked for, about 0 for kinks unrelated to it;
  the + 2 shrinks a record with one or two kinks towards 0 (ours);
* ``travel_share`` = the OP travel ended by consistent kinks (between two kinks) over the OP's
  whole path length ``sum |dOP|``, in [0, 1];
* ``per_hour``: kinks per hour (reported, not weighed: it did not separate on the train split).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..strict_json import finite_or_none
from .signals import Array, pv_noise

KINK_WINDOW = 30  # samples either side of a kink (20, 30, 40 tried on the train split)
KINK_SIGMAS = 4.0


@dataclass(frozen=True)
class KinkResult:
    kinks: int
    per_hour: float
    consistency: float  # in [-1, 1]
    travel_share: float  # in [0, 1]
    window: int
    at: tuple[int, ...]  # window indices of the kinks
    source: str = (
        "slope kinks of the level (ours: piecewise-linear breakpoints with a noise threshold)"
    )

    def as_dict(self) -> dict[str, Any]:
        return {
            "kinks": self.kinks,
            "per_hour": finite_or_none(self.per_hour),
            "consistency": finite_or_none(self.consistency),
            "travel_share": finite_or_none(self.travel_share),
            "window_samples": self.window,
            "source": self.source,
        }


@functools.cache
def kink_kernel(w: int) -> Array:
    """Filter of ``2 w + 1`` taps whose output at ``k`` is the slope change at ``k`` of the
    least-squares fit ``a + b t + c t^2 + d max(t, 0)`` over ``t = -w .. w`` (the ``d``
    coefficient): a break of the slope at ``k``, beyond what a constant curvature explains
    (a healthy valve following a ramping OP bends the level smoothly)."""
    t = np.arange(-w, w + 1, dtype=np.float64)
    x = np.column_stack([np.ones_like(t), t, t * t, np.maximum(t, 0.0)])
    c = np.array(np.linalg.pinv(x)[3], dtype=np.float64)
    c.flags.writeable = False  # cached: one per window, shared by every call
    return c


def slope_change(pv: Array, w: int) -> Array:
    """``db(k)`` for ``k = w .. n - w - 1`` (index ``k - w`` of the result), per sample."""
    c = kink_kernel(w)
    return np.asarray(np.convolve(pv, c[::-1], mode="valid"), dtype=np.float64)


def _peaks(score: Array, limit: float, w: int) -> list[int]:
    cand = np.flatnonzero(score > limit)
    taken = np.zeros(score.size, dtype=bool)
    out: list[int] = []
    for i in cand[np.argsort(-score[cand], kind="stable")].tolist():
        if not taken[max(0, i - w) : i + w + 1].any():
            out.append(i)
        taken[i] = True
    return sorted(out)


def kink_test(pv: Array, op: Array, dt: float, pv_step: float, gain: float, lag: int) -> KinkResult:
    """Kinks of the level ``pv`` against ``op`` (the analysed window, same length, unshifted);
    ``gain`` and ``lag`` from the stem proxy (:func:`.stem.stem_proxy`), ``pv_step`` the
    recorded PV step when quantised or compressed (else 0). See the module docstring."""
    n = pv.size
    w = KINK_WINDOW
    hours = n * dt / 3600.0
    if n < 4 * w + 2:
        nan = float("nan")
        return KinkResult(0, nan, nan, nan, w, ())
    db = slope_change(pv, w)
    sigma = pv_noise(pv, pv_step) * float(np.linalg.norm(kink_kernel(w)))
    score = np.abs(db) / max(sigma, 1e-12)
    idx = _peaks(score, KINK_SIGMAS, w)
    k = np.asarray(idx, dtype=np.intp) + w  # window indices
    per_hour = len(idx) / hours if hours > 0 else float("nan")
    if not idx:
        return KinkResult(0, per_hour, 0.0, 0.0, w, ())
    h = w // 2
    sg = 1.0 if gain >= 0 else -1.0
    # OP travel from w/2 after the previous kink (the window start for the first) to w/2
    # before this one, the OP shifted by the proxy's lag
    ends = np.clip(k - lag - h, 0, n - 1)
    begins = np.clip(np.concatenate([[0], k[:-1] - lag + h]), 0, n - 1)
    travel = op[ends] - op[begins]
    agree = np.sign(db[k - w] * travel) * sg
    consistency = float(agree.sum()) / (len(idx) + 2)
    path = float(np.abs(np.diff(op)).sum())
    between = agree[1:] > 0  # travel ended by a consistent kink, since the previous kink
    share = float(np.abs(travel[1:][between]).sum()) / path if path > 0 else 0.0
    return KinkResult(len(idx), per_hour, consistency, min(share, 1.0), w, tuple(int(x) for x in k))
