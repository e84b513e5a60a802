import numpy as np
import pytest
from hypothesis import given, strategies as st

from vehicle.thrusters import (PWM_NEUTRAL_US, T200_MAX_FORWARD_N, T200_MAX_REVERSE_N, pwm_to_thrust,
                               thrust_to_pwm)


def test_published_end_points():
    assert pwm_to_thrust(1100) == pytest.approx(-39.9, abs=0.05)
    assert pwm_to_thrust(1900) == pytest.approx(51.5, abs=0.05)
    assert T200_MAX_REVERSE_N == pytest.approx(39.9, abs=0.05)
    assert T200_MAX_FORWARD_N == pytest.approx(51.5, abs=0.05)


def test_dead_band_and_neutral():
    assert np.all(pwm_to_thrust(np.array([1472, 1500, 1528])) == 0)
    assert thrust_to_pwm(0.0) == PWM_NEUTRAL_US
    assert thrust_to_pwm(1e-6) >= 1528 and thrust_to_pwm(-1e-6) <= 1472


def test_monotonic_and_saturating():
    pwm = np.linspace(1000, 2000, 401)
    assert np.all(np.diff(pwm_to_thrust(pwm)) >= 0)
    assert thrust_to_pwm(100.0) == 1900 and thrust_to_pwm(-100.0) == 1100


@given(st.floats(-T200_MAX_REVERSE_N, T200_MAX_FORWARD_N).filter(lambda f: abs(f) > 1e-3))
def test_round_trip_outside_dead_band(force):
    assert pwm_to_thrust(thrust_to_pwm(force)) == pytest.approx(force, abs=1e-6)
