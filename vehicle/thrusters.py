"""Thrusters: allocation tau = B f, and the T200 thrust <-> PWM map.

Allocation: thruster i at body position r_i pushing along unit vector d_i contributes the
wrench [d_i; r_i x d_i] (Fossen 2011, eq. 11.4), so column i of B is exactly that.

T200 map: Blue Robotics' published bollard-pull data at 16 V (Basic ESC), sampled at the points
below (us -> kgf); the table is interpolated linearly both ways. The dead band 1472-1528 us
gives zero thrust; force -> PWM maps 0 N to the 1500 us centre and each sign to its own branch.
"""

from __future__ import annotations

import numpy as np

KGF_TO_N = 9.80665

# (pulse width us, thrust kgf), Blue Robotics T200 performance data, 16 V. Points between
# 1100 and 1900 us read from the published chart/table (docs/MODEL.md gives the sources).
T200_16V_TABLE = np.array([
    (1100, -4.07), (1184, -2.94), (1300, -1.44), (1472, 0.0), (1528, 0.0),
    (1624, 0.87), (1700, 1.82), (1728, 2.22), (1840, 4.25), (1864, 4.71), (1900, 5.25),
])
PWM_NEUTRAL_US = 1500.0
PWM_MIN_US = 1100.0
PWM_MAX_US = 1900.0
_PWM = T200_16V_TABLE[:, 0]
_THRUST_N = T200_16V_TABLE[:, 1] * KGF_TO_N
_REV = _PWM <= 1472   # reverse branch, ending at the dead band's lower edge
_FWD = _PWM >= 1528   # forward branch, starting at the dead band's upper edge

T200_MAX_FORWARD_N = float(_THRUST_N[-1])
T200_MAX_REVERSE_N = float(-_THRUST_N[0])


def allocation_matrix(thrusters) -> np.ndarray:
    """B (6 x n) from thruster positions and directions (ThrusterSpec sequence)."""
    cols = []
    for t in thrusters:
        d = np.asarray(t.direction, dtype=float)
        r = np.asarray(t.position_m, dtype=float)
        cols.append(np.concatenate([d, np.cross(r, d)]))
    return np.array(cols).T


def pwm_to_thrust(pwm_us) -> np.ndarray:
    """Thrust (N) for a pulse width (us); clamped to the 1100-1900 us table."""
    return np.interp(np.clip(pwm_us, PWM_MIN_US, PWM_MAX_US), _PWM, _THRUST_N)


def thrust_to_pwm(thrust_n) -> np.ndarray:
    """Pulse width (us) for a thrust (N): the inverse table, saturating at the table's ends."""
    f = np.asarray(thrust_n, dtype=float)
    reverse = np.interp(f, _THRUST_N[_REV], _PWM[_REV])
    forward = np.interp(f, _THRUST_N[_FWD], _PWM[_FWD])
    return np.where(f > 0, forward, np.where(f < 0, reverse, PWM_NEUTRAL_US))
