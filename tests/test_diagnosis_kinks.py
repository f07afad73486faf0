"""The level's slope kinks (plc_runtime/diagnosis/kinks.py): a sticky valve makes the level
piecewise linear with kinks in the direction of the accumulated OP travel; a healthy one keeps
the slope following the OP smoothly (fourth round, docs/diagnosis.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plc_runtime.diagnosis import DiagnosisSettings, diagnose
from plc_runtime.diagnosis.kinks import KINK_WINDOW, kink_kernel, kink_test, slope_change
from plc_runtime.diagnosis.stem import stem_proxy

Array = np.ndarray


def level_loop(
    stick: float,
    *,
    n: int = 720,
    dt: float = 10.0,
    noise: float = 0.05,
    quant: float = 0.0,
    sign: float = 1.0,
    seed: int = 3,
) -> tuple[Array, Array, Array]:
    """A PI level loop at 10 s: PV slope = sign * ki * (stem - outflow + load); the valve is
    healthy (``stick`` 0) or holds its stem until the OP has moved ``stick`` % away, then
    jumps to the OP (a dead band with full slips). A slow sinusoidal load makes the OP travel."""
    rng = np.random.default_rng(seed)
    ki, kc = 1.0 / 500.0, 2.0
    ti = 3.0 / (kc * ki)
    t = np.arange(n) * dt
    load = 3.0 * np.sin(2 * np.pi * t / 3000.0) + 1.5 * np.sin(2 * np.pi * t / 1700.0 + 1.0)
    sp = np.full(n, 50.0)
    y, u, x, e_prev = 50.0, 50.0, 50.0, 0.0
    pv, op = np.empty(n), np.empty(n)
    for k in range(n):
        ym = y + rng.normal(0.0, noise)
        if quant > 0:
            ym = round(ym / quant) * quant
        e = sp[k] - ym
        u = u + sign * kc * ((e - e_prev) + dt / ti * e)
        e_prev = e
        if stick <= 0 or abs(u - x) >= stick:
            x = u
        pv[k], op[k] = ym, u
        y += sign * dt * ki * (x - 50.0 + load[k])
    return sp, pv, op


def _kinks(stick: float, **kw: float) -> tuple[float, float, int]:
    _sp, pv, op = level_loop(stick, **kw)  # type: ignore[arg-type]
    step = float(kw.get("quant", 0.0))
    p = stem_proxy(pv, op, 10.0, True, step)
    r = kink_test(pv, op, 10.0, step, p.gain, p.lag)
    json.dumps(r.as_dict(), allow_nan=False)
    return r.consistency, r.travel_share, r.kinks


def test_the_kink_filter_is_the_change_of_the_least_squares_slope() -> None:
    w = KINK_WINDOW
    k0 = 100
    t = np.arange(240, dtype=np.float64)
    pv = np.where(t < k0, 0.1 * t, 0.1 * k0 + 0.3 * (t - k0))  # slope 0.1 then 0.3
    db = slope_change(pv, w)
    assert db[k0 - w] == pytest.approx(0.2)
    assert int(np.argmax(np.abs(db))) == k0 - w
    assert np.allclose(db[: k0 - 2 * w], 0.0, atol=1e-12)
    assert np.allclose(db[k0 + 1 :], 0.0, atol=1e-12)
    # a constant curvature (a healthy valve on an OP ramp) is not a kink
    assert np.allclose(slope_change(0.01 * t * t, w), 0.0, atol=1e-9)
    assert kink_kernel(w).sum() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("noise, quant", [(0.05, 0.0), (0.1, 0.0), (0.02, 0.1)])
def test_a_sticky_level_kinks_the_way_the_op_asked_and_a_healthy_one_does_not(
    noise: float, quant: float
) -> None:
    cons_s, share_s, n_s = _kinks(4.0, noise=noise, quant=quant)
    cons_h, share_h, _ = _kinks(0.0, noise=noise, quant=quant)
    assert n_s >= 4
    assert cons_s > 0.4
    assert share_s > 0.05
    assert cons_h < 0.2
    assert share_h < 0.02


def test_the_process_gain_sign_is_read_not_assumed() -> None:
    cons, share, _ = _kinks(4.0, sign=-1.0)
    assert cons > 0.4
    assert share > 0.05


def test_too_short_a_window_gives_undefined_evidence_and_strict_json() -> None:
    _sp, pv, op = level_loop(4.0, n=60)
    r = kink_test(pv, op, 10.0, 0.0, 1.0, 0)
    assert not np.isfinite(r.consistency)
    json.dumps(r.as_dict(), allow_nan=False)


def test_the_diagnosis_weighs_the_kinks_on_level_loops_only() -> None:
    sp, pv, op = level_loop(4.0)
    st = DiagnosisSettings(quantify=False)
    lvl = diagnose(sp, pv, op, 10.0, st, tag="LIC1").as_dict()
    json.dumps(lvl, allow_nan=False)
    assert lvl["evidence"]["kink_consistency"] > 0.4
    assert lvl["evidence"]["kink_share"] > 0.05
    flow = diagnose(sp, pv, op, 10.0, st, tag="FIC1").as_dict()
    assert flow["evidence"]["kink_consistency"] == 0.0
    assert flow["evidence"]["kink_share"] == 0.0
