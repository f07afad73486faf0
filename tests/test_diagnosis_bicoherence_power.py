"""The bicoherence test on records too short for it (fourth round, branch h2-misses).

With K segments the significance level of the squared bicoherence is chi2_0.95(2) / (2K) and
our NGI subtracts the null mean (1/K)(1 + 1.645/sqrt(L)) as well; since b2 <= 1 (Cauchy-Schwarz)
the NGI cannot exceed the published 0.001 when K <= 4. Before this round such a record was
reported as "no stiction" (linear) whatever it held: a decision the data could not have
reached. It is now "undecided"."""

from __future__ import annotations

import numpy as np

from plc_runtime.diagnosis.bicoherence import (
    NGI_THRESHOLD,
    bicoherence_test,
    max_ngi,
    ngi_nli,
    squared_bicoherence,
)


def _coupled(n: int, seed: int) -> np.ndarray:
    """Quadratically phase-coupled harmonics (f1, f2, f1 + f2) with a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    f1, f2 = 5 / 64, 9 / 64
    p1, p2 = rng.uniform(0, 2 * np.pi, 2)
    x = np.cos(2 * np.pi * f1 * t + p1) + np.cos(2 * np.pi * f2 * t + p2)
    return np.asarray(
        x + 0.8 * np.cos(2 * np.pi * (f1 + f2) * t + p1 + p2) + 0.2 * rng.standard_normal(n)
    )


def test_max_ngi_bounds_the_index() -> None:
    for n in (128, 160, 192, 256, 64 * 60):
        b2, k = squared_bicoherence(_coupled(n, 1))
        ngi, _ = ngi_nli(b2, k)
        assert ngi <= max_ngi(k, int(np.isfinite(b2).sum())) + 1e-12
    assert max_ngi(4, 465) < NGI_THRESHOLD  # four segments: the test cannot say "nonlinear"
    assert max_ngi(10, 465) > NGI_THRESHOLD


def test_too_few_segments_is_undecided_not_linear() -> None:
    dt, period = 1.0, 12.8  # 64 / 5 samples: about 13 samples a period, no decimation
    err = _coupled(180, 2)  # (180 - 64) // 32 + 1 = 4 segments
    r = bicoherence_test(err, err, -err, dt, period, True)
    assert r.segments == 4
    assert r.even_odd_ratio >= 0.1  # not the half-wave symmetric blind spot
    assert r.decision == "undecided"


def test_enough_segments_still_decides() -> None:
    dt, period = 1.0, 12.8
    err = _coupled(64 * 60, 2)
    assert bicoherence_test(err, err, -err, dt, period, True).decision == "stiction"
    noise = np.random.default_rng(4).standard_normal(64 * 60)
    r = bicoherence_test(noise, noise, -noise, dt, period, True)
    assert r.decision in ("no stiction", "undecided")
    assert r.segments > 4
