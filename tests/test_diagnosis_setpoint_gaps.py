"""A set-point stored on change (empty cells between changes) or not recorded at all is no
reason to leave a loop unjudged (plc_runtime.diagnosis.quality.hold_setpoint)."""

from __future__ import annotations

import numpy as np

from plc_runtime.diagnosis import diagnose
from plc_runtime.diagnosis.quality import hold_setpoint
from sim_rig.loop_families import generate


def test_gaps_hold_the_last_value_and_the_first_fills_the_start() -> None:
    nan = np.nan
    held, flag = hold_setpoint(np.array([nan, 2.0, nan, nan, 5.0, nan]), np.zeros(6))
    assert held.tolist() == [2.0, 2.0, 2.0, 2.0, 5.0, 5.0] and flag is not None
    same, none = hold_setpoint(np.array([1.0, 2.0]), np.zeros(2))
    assert none is None and same.tolist() == [1.0, 2.0]
    med, flag = hold_setpoint(np.full(3, nan), np.array([1.0, 7.0, 3.0]))
    assert med.tolist() == [3.0, 3.0, 3.0] and flag is not None and "median" in flag


def test_a_loop_with_its_set_point_stored_on_change_is_judged_as_with_every_sample() -> None:
    g = next(generate(1, seed=3, split="train", profile="dcs10"))
    sparse = g.sp.copy()
    sparse[np.flatnonzero(np.diff(g.sp, prepend=np.nan) == 0.0)] = np.nan  # on change only
    assert np.isnan(sparse).mean() > 0.9
    full = diagnose(g.sp, g.pv, g.op, g.case.dt_s, auto=g.auto, tag=g.name)
    held = diagnose(sparse, g.pv, g.op, g.case.dt_s, auto=g.auto, tag=g.name)
    assert held.verdict == full.verdict and held.stiction_index == full.stiction_index
    assert "set-point held over its gaps" in held.quality.flags
    none = diagnose(np.full_like(g.sp, np.nan), g.pv, g.op, g.case.dt_s, auto=g.auto, tag=g.name)
    assert none.verdict != "not judged"
