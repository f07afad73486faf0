"""The Hammerstein grid test (after Srinivasan et al. 2005; our formulation) on loops written
out by hand: a sticky valve's band is found, a healthy valve's is not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plc_runtime.blocks.stiction import He
from plc_runtime.diagnosis.hgrid import MAX_SAMPLES, hammerstein_test, stick_slip


def first_order_loop(
    band: float, integrating: bool, n: int = 720, seed: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """A PI loop around a first-order (or integrating) process at 1 s, PV noise 0.05, a slow
    random-walk load; the stem follows OP through a dead band of width ``band`` (0: healthy),
    set-point steps every 120 samples. Returns (pv, op)."""
    rng = np.random.default_rng(seed)
    pv, op = np.empty(n), np.empty(n)
    y, stem, u, load, sp = 50.0, 50.0, 50.0, 0.0, 50.0
    kc, ti = (0.4, 20.0) if integrating else (0.5, 8.0)
    integ = u
    for k in range(n):
        if k % 120 == 0:
            sp = 50.0 + rng.choice([-3.0, 3.0])
        load += 0.002 * rng.standard_normal()
        if integrating:
            y += 0.05 * (stem - 50.0) + load
        else:
            y += (stem + load - y) / 5.0
        meas = y + 0.05 * rng.standard_normal()
        e = sp - meas
        integ += kc * e / ti
        u = float(np.clip(integ + kc * e, 0.0, 100.0))
        if abs(u - stem) > band / 2.0:  # the dead band: the stem trails OP by band/2
            stem = u - np.sign(u - stem) * band / 2.0
        pv[k], op[k] = meas, u
    return pv, op


@pytest.mark.parametrize(
    ("integrating", "min_reduction"),
    [(False, 0.1), (True, 0.02)],  # a level: the differenced noise dominates the residual
    ids=["self-regulating", "integrating"],
)
def test_a_sticky_loop_shows_its_band_and_a_healthy_one_none(
    integrating: bool, min_reduction: float
) -> None:
    pv, op = first_order_loop(2.0, integrating)
    r = hammerstein_test(pv, op, 1.0, integrating)
    assert r.kind == ("pv difference" if integrating else "pv")
    assert r.reduction > min_reduction
    assert r.lr > 15.0  # far beyond chi2(1)'s 3.84
    assert 1.0 < r.band < 3.0
    pv, op = first_order_loop(0.0, integrating)
    r = hammerstein_test(pv, op, 1.0, integrating)
    assert r.reduction < 0.005
    assert r.lr < 3.84


@pytest.mark.parametrize("integrating", [False, True], ids=["self-regulating", "integrating"])
def test_the_band_takes_most_of_what_the_op_explains_only_when_there_is_one(
    integrating: bool,
) -> None:
    """The relative reduction, (SSE_linear - SSE_best) / (SSE_ar - SSE_best + ...), at every
    rate: a clear share of the OP's part for a 2 % dead band, next to none for a healthy valve
    (the band search's fit to noise is held down by REL_DOF and by the bands' upper limit)."""
    sticky = hammerstein_test(*first_order_loop(2.0, integrating), 1.0, integrating)
    healthy = hammerstein_test(*first_order_loop(0.0, integrating), 1.0, integrating)
    assert len(sticky.relative) == len(healthy.relative) == 3
    assert min(sticky.relative) > 0.1
    assert max(healthy.relative) < 0.05
    doc = json.loads(json.dumps(sticky.as_dict(), allow_nan=False))
    assert doc["relative_rates"] == [1, 2, 4]


def test_a_window_too_short_for_the_slowest_rate_leaves_it_undefined() -> None:
    pv, op = first_order_loop(2.0, False, n=200)
    r = hammerstein_test(pv, op, 1.0, False)
    assert np.isfinite(r.relative[0]) and np.isfinite(r.relative[1])
    assert np.isnan(r.relative[2])
    assert json.loads(json.dumps(r.as_dict(), allow_nan=False))["relative"][2] is None


def test_the_two_parameter_block_with_no_jump_is_the_dead_band() -> None:
    u = np.array([0.0, 1.0, 2.0, 1.5, 0.5, -1.0, 0.0])
    d = np.array([0.0, 1.0, 2.0])
    x = stick_slip(u, d / 2.0, d / 2.0)
    np.testing.assert_allclose(x[:, 0], u)
    np.testing.assert_allclose(x[:, 1], [0.0, 0.5, 1.5, 1.5, 1.0, -0.5, -0.5])
    np.testing.assert_allclose(x[:, 2], [0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0])


def test_the_grid_block_is_the_runtimes_he_block() -> None:
    """The vectorised recursion gives the runtime's He valve's stems, jumps included."""
    rng = np.random.default_rng(4)
    u = 50.0 + np.cumsum(rng.standard_normal(600)) * 0.4
    fs = np.array([0.0, 0.3, 1.0, 2.5, 4.0])
    fd = np.array([0.0, 0.3, 0.2, 1.0, 0.0])  # dead bands and stick-slip with a jump
    valves = He(fs.size, fs=fs, fd=fd, saturate_to_bound=False)
    valves.reset(np.full(fs.size, u[0]))
    np.testing.assert_allclose(stick_slip(u, fs, fd), valves.run(u).T, rtol=0, atol=1e-12)


def test_the_result_is_strict_json_also_when_undefined() -> None:
    pv, op = first_order_loop(2.0, False)
    for r in (
        hammerstein_test(pv, op, 1.0, False),
        hammerstein_test(pv[:20], op[:20], 1.0, False),
        hammerstein_test(pv, np.full(pv.size, 40.0), 1.0, True),
    ):
        doc = r.as_dict()
        json.dumps(doc, allow_nan=False)
        assert set(doc) >= {"reduction", "reductions", "lr", "band", "band_share", "jump", "source"}
    assert hammerstein_test(pv[:20], op[:20], 1.0, False).as_dict()["reduction"] is None


def test_a_long_record_is_read_over_its_last_max_samples() -> None:
    pv, op = first_order_loop(2.0, False, n=MAX_SAMPLES + 500)
    r = hammerstein_test(pv, op, 1.0, False)
    assert r == hammerstein_test(pv[-MAX_SAMPLES:], op[-MAX_SAMPLES:], 1.0, False)
    assert r.n < MAX_SAMPLES
