"""The loop-type guess from the data (plc_runtime.diagnosis.looptype.from_data) on small
closed PI loops simulated here: a fast flow loop, an integrating level loop and a lagging
(two lags and a dead time) analyser loop, each with measurement noise and a load."""

from __future__ import annotations

import numpy as np
import pytest

from plc_runtime.diagnosis.looptype import (
    FEATURES,
    GUESSES,
    MIN_SAMPLES_ARX,
    _ccf,
    at_fitted_sample_time,
    class_scores,
    data_features,
    from_data,
    impulse_response,
    resolve,
)

Array = np.ndarray


def closed_loop(kind: str, seed: int, n: int = 720, dt: float = 10.0) -> tuple[Array, Array]:
    """(pv, op) of a PI loop recorded at ``dt``, simulated at 1 s: set-point 50, a load of
    filtered random steps, white measurement noise 0.1 %."""
    rng = np.random.default_rng(seed)
    sub = int(dt)
    steps = n * sub
    load = np.cumsum(np.where(rng.random(steps) < 0.002, rng.normal(0, 2.0, steps), 0.0))
    if kind == "flow":  # tau 3 s, gain 1
        kc, ti = 0.3, 5.0
    elif kind == "level":  # PV slope = (OP - outflow) / 600 s
        kc, ti = 2.0, 1200.0
    else:  # two lags 120 s and 30 s, dead time 20 s, gain 1
        kc, ti = 0.6, 150.0
    x1 = x2 = 50.0
    op = 50.0
    delay = [50.0] * 20
    pv_rec, op_rec = np.zeros(n), np.zeros(n)
    integral = 0.0
    for k in range(steps):
        if kind == "flow":
            x1 += (op + load[k] - 50.0 - x1 + 50.0) / 3.0
            pv = x1
        elif kind == "level":
            x1 += (op - 50.0 + load[k]) / 600.0
            pv = x1
        else:
            delay.append(op + load[k])
            u = delay.pop(0)
            x1 += (u - x1) / 120.0
            x2 += (x1 - x2) / 30.0
            pv = x2
        if k % sub == 0:
            meas = pv + 0.1 * rng.standard_normal()
            e = 50.0 - meas
            integral += e * dt / ti
            op = float(np.clip(50.0 + kc * (e + integral), 0.0, 100.0))
            pv_rec[k // sub], op_rec[k // sub] = meas, op
    return pv_rec, op_rec


@pytest.mark.parametrize(("kind", "expected"), [("flow", "flow"), ("level", "level")])
def test_the_type_of_a_simulated_closed_loop_is_found(kind: str, expected: str) -> None:
    right = sum(from_data(*closed_loop(kind, seed), 10.0) == expected for seed in range(6))
    assert right >= 5, (kind, right)


def test_a_lagging_loop_is_not_called_integrating() -> None:
    # the lagging class is the weak one (about half right on the train windows): this loop
    # is called flow, never level
    guesses = [from_data(*closed_loop("lagging", seed), 10.0) for seed in range(6)]
    assert "level" not in guesses, guesses


def test_the_features_are_finite_and_the_guess_a_loop_type() -> None:
    pv, op = closed_loop("level", 3)
    f = data_features(pv, op, 10.0)
    assert f.shape == (len(FEATURES),) and np.all(np.isfinite(f))
    assert class_scores(pv, op, 10.0).shape == (len(GUESSES),)
    assert from_data(pv, op, 10.0) in GUESSES
    # constant signals, a constant OP: no error, a valid type
    flat = np.full(500, 50.0)
    assert from_data(flat, flat, 1.0) in GUESSES
    assert from_data(pv, np.full(pv.size, 40.0), 10.0) in GUESSES


def test_a_short_window_falls_back_to_the_cross_correlation_guess() -> None:
    rng = np.random.default_rng(4)
    op = 50 + np.cumsum(rng.standard_normal(MIN_SAMPLES_ARX - 1)) * 0.2
    level = np.cumsum(op - op.mean()) * 0.05 + 0.01 * rng.standard_normal(op.size)
    assert from_data(level, op, 1.0) == "level"
    assert resolve("auto", None, level[:10], op[:10], 1.0)[1].startswith("default")
    assert resolve("auto", None, level, op, 1.0) == ("level", "guessed from the data")


def test_the_fft_cross_correlation_is_the_direct_sum() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.standard_normal(300), rng.standard_normal(300)
    b[3:] += a[:-3]
    c = _ccf(a, b, 10)
    direct = [float(np.dot(a[: a.size - k], b[k:])) / ((a.size - k) * a.std() * b.std())
              for k in range(11)]  # fmt: skip
    assert np.allclose(c, direct)
    assert int(np.argmax(c)) == 3
    assert np.all(_ccf(np.ones(50), b[:50], 5) == 0.0)


def test_the_impulse_response_of_a_known_arx_model_is_recovered() -> None:
    # y(k) = 0.5 y(k-1) + 2 u(k-2) + e: impulse response 0, 2, 1, 0.5, ...
    rng = np.random.default_rng(6)
    u = rng.standard_normal(3000)
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 0.5 * y[k - 1] + 2.0 * u[k - 2] + 0.01 * rng.standard_normal()
    g = impulse_response(np.cumsum(y), np.cumsum(u))
    assert np.allclose(g[:5], [0.0, 2.0, 1.0, 0.5, 0.25], atol=0.02)


def test_a_fast_record_is_read_at_the_fitted_sample_time() -> None:
    """The rig's 0.2 s record is guessed from its 1 s block means (the model's features are
    read per sample and were fitted on 1-60 s records)."""
    rng = np.random.default_rng(3)
    pv = np.cumsum(rng.standard_normal(2000)) * 0.01 + 15.0
    op = 50.0 + rng.standard_normal(2000)
    slow_pv, slow_op, slow_dt = at_fitted_sample_time(pv, op, 0.2)
    assert slow_dt == pytest.approx(1.0) and slow_pv.size == 400
    np.testing.assert_allclose(slow_pv, pv.reshape(-1, 5).mean(axis=1))
    assert from_data(pv, op, 0.2) == from_data(slow_pv, slow_op, 1.0)
    same = at_fitted_sample_time(pv, op, 10.0)
    assert same[0] is pv and same[2] == 10.0


@pytest.mark.parametrize(("n", "dt"), [(300, 0.02), (2000, 0.001), (70, 0.5)])
def test_a_short_fast_record_still_gets_a_guess(n: int, dt: float) -> None:
    """Block means to 1 s leave too few samples: the record as recorded is read instead (the
    block means once went to the low-pass with 6-9 samples and raised)."""
    rng = np.random.default_rng(1)
    pv = 50 + rng.standard_normal(n)
    op = 40 + np.cumsum(rng.standard_normal(n)) * 0.1
    assert from_data(pv, op, dt) in GUESSES
    sp = np.full(n, 50.0)
    from plc_runtime.diagnosis import DiagnosisSettings, diagnose

    d = diagnose(sp, pv, op, dt, DiagnosisSettings(quantify=False))
    assert d.loop_type in GUESSES
