"""The pool closed loop (section 5 / Table 6): IIFDS every cycle + NMPC (RTI) against the plant."""

from __future__ import annotations

import numpy as np

from auvhil.runner import simulate


def test_pool_closed_loop_reaches_the_goal_without_collision():
    # Untimed (see test_nmpc.UNTIMED): this test is about tracking, not about the machine.
    res = simulate("pool", mode="rti", time_budget_s=5.0)
    m, tm = res.metrics, res.timing
    assert m["reached_goal"], m
    assert m["min_clearance_m"] > 0.05, m["min_clearance_m"]          # vehicle centre to sphere surface
    assert m["reference_error_m"]["rms"] <= 0.015, m["reference_error_m"]
    assert m["cross_track_m"]["rms"] <= 0.015, m["cross_track_m"]
    assert tm["limit_violations"] == 0 and tm["max_abs_thrust_n"] <= 40.0 + 1e-9
    assert tm["solver_failures"] == 0, tm["statuses"]
    assert np.all(np.isfinite(res.trace["x"]))
