"""PI controller (plc_runtime/blocks/pi.py): positional form ``u = Kc (b SP - PV) + I`` with
``I += Kc dt/Ti (SP - PV)``, conditional-integration anti-windup, hold, manual/auto, set_gains.

The plants are tiny first-order models written here: ``y += dt/tau * (K*(u - u0) + y0 - y)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from plc_runtime.blocks import BlockParamError, PIController

DT = 0.2
KC, TI = 4.0, 12.0
KI = KC * DT / TI  # integral increment per scan and cm of error: 4*0.2/12 = 1/15


class Plant:
    """First-order plant, steady state y = y0 + K*(u - u0)."""

    def __init__(self, K: float, tau: float, y: float, u0: float = 0.0, y0: float = 0.0) -> None:
        self.K, self.tau, self.y, self.u0, self.y0 = K, tau, y, u0, y0

    def step(self, u: float) -> float:
        self.y += DT / self.tau * (self.K * (u - self.u0) + self.y0 - self.y)
        return self.y


def pi1(**params) -> PIController:
    return PIController(dt=DT, batch=1, **{"kc": KC, "ti_s": TI, **params})


def a(x: float) -> np.ndarray:
    return np.array([x])


def step(pi: PIController, sp: float, pv: float) -> float:
    return float(pi.step(a(sp), a(pv))[0])


# --------------------------------------------------------------------------------------------


def test_positional_form_by_hand() -> None:
    # reset(20, sp=10, pv=10): I = 20 - 4*(10 - 10) = 20.
    # step(12, 10): e = 2, P = 8, I = 20 + 2/15 -> u = 28 + 2/15
    # step(12, 10.5): e = 1.5, P = 6, I = 20 + 2/15 + 1.5/15 -> u = 26 + 3.5/15
    pi = pi1()
    pi.reset(a(20.0), a(10.0), a(10.0))
    assert step(pi, 12.0, 10.0) == pytest.approx(28.0 + 2.0 / 15.0, abs=1e-12)
    assert step(pi, 12.0, 10.5) == pytest.approx(26.0 + 3.5 / 15.0, abs=1e-12)


def test_reset_is_bumpless() -> None:
    pi = pi1()
    pi.reset(a(37.5), a(15.0), a(14.0))
    # e = 1 at reset: the first step adds only one integral increment
    assert step(pi, 15.0, 14.0) == pytest.approx(37.5 + KI, abs=1e-12)


@pytest.mark.parametrize(
    ("K", "tau", "u0", "y0", "sp0", "sp1"),
    [
        (0.5, 20.0, 0.0, 0.0, 10.0, 15.0),  # small self-regulating plant
        (8.9, 319.8, 22.5, 15.0, 12.0, 15.0),  # rig-study section 1, linearised at 15 cm
    ],
)
def test_closed_loop_settles_with_zero_steady_state_error(K, tau, u0, y0, sp0, sp1) -> None:
    u_start = u0 + (sp0 - y0) / K  # equilibrium at sp0
    plant = Plant(K, tau, sp0, u0, y0)
    pi = pi1()
    pi.reset(a(u_start), a(sp0), a(sp0))
    ys, us = [], []
    for _ in range(int(1200 / DT)):
        u = step(pi, sp1, plant.y)
        us.append(u)
        ys.append(plant.step(u))
    ys_a = np.array(ys)
    assert ys_a[int(5 / DT)] > sp0 + 0.05  # it responded
    assert abs(ys_a[-1] - sp1) < 1e-6  # no steady-state error (P alone would leave one)
    assert abs(us[-1] - (u0 + (sp1 - y0) / K)) < 1e-5
    assert np.all((np.array(us) >= 0.0) & (np.array(us) <= 100.0))


class TestAntiWindup:
    K, TAU = 0.5, 20.0  # the plant reaches at most 0.5 * 100 = 50 cm and at least 0 cm

    def _settled(self):
        plant = Plant(self.K, self.TAU, 15.0)
        pi = pi1()
        pi.reset(a(30.0), a(15.0), a(15.0))  # equilibrium: 15 = 0.5 * 30
        return plant, pi

    @pytest.mark.parametrize(
        ("sp_bad", "limit"),
        [(80.0, 100.0), (52.0, 100.0), (-20.0, 0.0), (-1.0, 0.0)],
    )
    def test_integral_does_not_wind_up_during_100_s_of_saturation(self, sp_bad, limit) -> None:
        # Conditional integration: while the output sits at a limit, the integral may only move
        # in a scan whose unsaturated output P + I stays inside the limits. With SP = 80 (or -20)
        # Kc*e alone saturates, so the integral must not move at all; with SP = 52 (or -1) it may
        # grow until P + I reaches the limit, never beyond.
        plant, pi = self._settled()
        i0 = i_prev = float(pi.integral[0])
        for _ in range(int(100 / DT)):
            pv = plant.y
            u = step(pi, sp_bad, pv)
            if abs(KC * (sp_bad - pv)) > 100.0:
                assert u == limit
            else:  # near the limit: the integral keeps P + I at (or just inside) it
                assert abs(u - limit) < 2.0
            i_now = float(pi.integral[0])
            p_term = KC * (sp_bad - pv)
            if i_now > i_prev:
                assert p_term + i_now <= 100.0 + 1e-9
            if i_now < i_prev:
                assert p_term + i_now >= 0.0 - 1e-9
            i_prev = i_now
            plant.step(u)
        if abs(KC * (sp_bad - plant.y)) > 100.0:
            assert float(pi.integral[0]) == i0
        else:
            assert abs(float(pi.integral[0]) - i0) < 100.0  # bounded by the output range
        # back to a reachable set-point: the output leaves the limit on the very first scan
        assert step(pi, 15.0, plant.y) != limit

    @pytest.mark.parametrize("sp_bad", [80.0, -20.0])
    def test_recovery_equals_a_loop_that_never_saturated(self, sp_bad) -> None:
        # Loop A spends 100 s at an unreachable set-point; loop B stays at SP = 15. Then B's plant
        # is put where A's plant is, and both run at SP = 15: with no wind-up the controllers are
        # in the same state, so the recoveries are identical (a wound-up integral of several
        # hundred % would keep A at its limit for a long time).
        plant_a, pi_a = self._settled()
        plant_b, pi_b = self._settled()
        for _ in range(int(100 / DT)):
            plant_a.step(step(pi_a, sp_bad, plant_a.y))
            plant_b.step(step(pi_b, 15.0, plant_b.y))
        assert abs(plant_a.y - 15.0) > 10.0  # A really was far away
        plant_b.y = plant_a.y
        ya, yb = [], []
        for _ in range(int(300 / DT)):
            ya.append(plant_a.step(step(pi_a, 15.0, plant_a.y)))
            yb.append(plant_b.step(step(pi_b, 15.0, plant_b.y)))
        np.testing.assert_allclose(ya, yb, atol=1e-9)
        assert abs(ya[-1] - 15.0) < 1e-3


class TestManualAuto:
    def _running(self):
        plant = Plant(0.5, 20.0, 10.0)
        pi = pi1()
        pi.reset(a(20.0), a(10.0), a(10.0))
        for _ in range(50):  # mid-transient after a set-point step to 15
            plant.step(step(pi, 15.0, plant.y))
        return plant, pi

    def test_manual_to_auto_is_bumpless(self) -> None:
        plant, pi = self._running()
        pi.set_manual(a(40.0))
        outs = []
        for _ in range(100):  # the plant moves while in manual
            outs.append(step(pi, 15.0, plant.y))
            plant.step(outs[-1])
        assert outs == [40.0] * 100
        pi.set_auto()
        pv = plant.y
        u_first = step(pi, 16.0, pv)  # new set-point and PV at the switch
        assert u_first == pytest.approx(40.0, abs=1e-9)
        plant.step(u_first)
        # then normal PI action from there: next output = 40 + Kc*(-(pv' - pv)) + KI*e'
        pv2 = plant.y
        u2 = step(pi, 16.0, pv2)
        assert u2 == pytest.approx(40.0 - KC * (pv2 - pv) + KI * (16.0 - pv2), abs=1e-9)
        for _ in range(int(600 / DT)):
            plant.step(step(pi, 16.0, plant.y))
        assert abs(plant.y - 16.0) < 1e-4

    def test_auto_to_manual_is_bumpless(self) -> None:
        plant, pi = self._running()
        u_last = step(pi, 15.0, plant.y)
        plant.step(u_last)
        pi.set_manual(None)
        got = [step(pi, 15.0, plant.y + d) for d in (0.0, 1.0, -3.0)]
        assert got == [u_last] * 3

    def test_manual_value_is_clamped(self) -> None:
        _, pi = self._running()
        pi.set_manual(a(130.0))
        assert step(pi, 15.0, 12.0) == 100.0


class TestHold:
    def test_hold_freezes_output_and_integral_then_resumes_bumplessly(self) -> None:
        plant = Plant(0.5, 20.0, 10.0)
        pi = pi1()
        pi.reset(a(20.0), a(10.0), a(10.0))
        for _ in range(30):
            u = step(pi, 15.0, plant.y)
            plant.step(u)
        i_before = pi.integral.copy()
        held = [float(pi.hold()[0]) for _ in range(25)]
        assert held == [u] * 25
        assert np.array_equal(pi.integral, i_before)
        pv = plant.y + 2.0  # the measurement comes back elsewhere
        assert step(pi, 15.0, pv) == pytest.approx(u, abs=1e-9)
        # the next scan is ordinary PI action from the resumed point
        u2 = step(pi, 15.0, pv + 0.5)
        assert u2 == pytest.approx(u - KC * 0.5 + KI * (15.0 - pv - 0.5), abs=1e-9)


class TestSetGains:
    def _mid(self):
        plant = Plant(0.5, 20.0, 10.0)
        pi = pi1()
        pi.reset(a(20.0), a(10.0), a(10.0))
        for _ in range(40):
            plant.step(step(pi, 15.0, plant.y))
        return plant, pi

    def test_set_gains_is_bumpless_and_uses_the_new_gains(self) -> None:
        plant, pi = self._mid()
        u = step(pi, 15.0, plant.y)
        plant.step(u)
        pi.set_gains(kc=8.0, ti_s=30.0)
        pv1 = plant.y
        u1 = step(pi, 15.0, pv1)
        assert u1 == pytest.approx(u, abs=1e-9)
        plant.step(u1)
        pv2 = plant.y
        # new gains: du = -Kc'*(pv2 - pv1) + Kc'*dt/Ti'*e
        u2 = step(pi, 15.0, pv2)
        assert u2 == pytest.approx(
            u1 - 8.0 * (pv2 - pv1) + 8.0 * DT / 30.0 * (15.0 - pv2), abs=1e-9
        )
        assert float(pi.params.kc) == 8.0 and float(pi.params.ti_s) == 30.0

    @pytest.mark.parametrize(
        "bad",
        [
            {"kc": -1.0},
            {"kc": 0.0},
            {"ti_s": 0.0},
            {"sp_weight": 1.5},
            {"out_min": 60.0, "out_max": 50.0},
            {"kd": 1.0},
            {"kc": np.array([1.0, 2.0])},
        ],
    )
    def test_invalid_gains_raise_and_change_nothing(self, bad) -> None:
        plant, pi = self._mid()
        _, twin = self._mid()
        params_before = pi.params
        with pytest.raises(BlockParamError):
            pi.set_gains(**bad)
        assert pi.params == params_before
        for key in ("kc", "ti_s", "sp_weight", "out_min", "out_max"):
            assert np.array_equal(pi.p[key], twin.p[key])
        outs, twin_outs = [], []
        for k in range(50):
            pv = plant.y
            outs.append(step(pi, 15.0 + (k > 20), pv))
            twin_outs.append(step(twin, 15.0 + (k > 20), pv))
            plant.step(outs[-1])
        assert outs == twin_outs

    def test_error_message_lists_accepted_parameters(self) -> None:
        _, pi = self._mid()
        with pytest.raises(BlockParamError) as exc:
            pi.set_gains(kd=1.0)
        for name in ("kc", "ti_s", "sp_weight", "out_min", "out_max"):
            assert name in str(exc.value)


class TestSetPointWeight:
    # Equilibrium u = 30 at SP = PV = 15; SP steps to 16 with PV still 15 (e = 1).
    @pytest.mark.parametrize(
        ("b", "expected"),
        [
            (1.0, 30.0 + 4.0 * 1.0 + KI),  # full kick Kc*dSP = 4, plus one integral increment
            (0.5, 30.0 + 2.0 + KI),  # Kc*b*dSP
            (0.0, 30.0 + KI),  # no proportional kick at all
        ],
    )
    def test_set_point_step(self, b: float, expected: float) -> None:
        pi = pi1(sp_weight=b)
        pi.reset(a(30.0), a(15.0), a(15.0))
        assert step(pi, 16.0, 15.0) == pytest.approx(expected, abs=1e-12)

    def test_pv_change_acts_fully_whatever_b(self) -> None:
        # P acts on PV with the full Kc for every b: PV 15 -> 14 at SP 15 gives +4 + KI.
        for b in (0.0, 0.5, 1.0):
            pi = pi1(sp_weight=b)
            pi.reset(a(30.0), a(15.0), a(15.0))
            assert step(pi, 15.0, 14.0) == pytest.approx(34.0 + KI, abs=1e-12)

    def test_b0_still_reaches_set_point(self) -> None:
        plant = Plant(0.5, 20.0, 15.0)
        pi = pi1(sp_weight=0.0)
        pi.reset(a(30.0), a(15.0), a(15.0))
        for _ in range(int(800 / DT)):
            plant.step(step(pi, 16.0, plant.y))
        assert abs(plant.y - 16.0) < 1e-6


def test_output_limits() -> None:
    pi = pi1(out_min=10.0, out_max=60.0)
    pi.reset(a(30.0), a(15.0), a(15.0))
    assert step(pi, 40.0, 15.0) == 60.0
    pi.reset(a(30.0), a(15.0), a(15.0))
    assert step(pi, 0.0, 15.0) == 10.0
    with pytest.raises(BlockParamError):
        pi1(out_min=50.0, out_max=50.0)
