"""Kinematics, paper eqs. (2)-(4): eta_dot = J(eta) nu, zyx Euler angles.

Frames: world NED (x north, y east, z down), body FRD (x forward, y starboard, z down);
eta = [x, y, z, phi, theta, psi], nu = [u, v, w, p, q, r] (eq. 1).
"""

from __future__ import annotations

from vehicle.backend import NumpyOps, ops_for

# |cos(theta)| below this is treated as the pitch singularity theta = +-90 deg of eq. (4).
PITCH_SINGULARITY_COS = 1e-6


class PitchSingularityError(ValueError):
    """T(eta) of eq. (4) does not exist at theta = +-90 deg."""


def rotation_body_to_ned(phi, theta, psi):
    """R(eta) of eq. (3)."""
    o = ops_for(phi, theta, psi)
    cphi, sphi = o.cos(phi), o.sin(phi)
    cth, sth = o.cos(theta), o.sin(theta)
    cpsi, spsi = o.cos(psi), o.sin(psi)
    return o.matrix([
        [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
        [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
        [-sth, cth * sphi, cth * cphi],
    ])


def angular_velocity_transform(phi, theta):
    """T(eta) of eq. (4); raises PitchSingularityError at theta = +-90 deg (numeric input)."""
    o = ops_for(phi, theta)
    cth = o.cos(theta)
    if o is NumpyOps and abs(float(cth)) < PITCH_SINGULARITY_COS:
        raise PitchSingularityError(
            f"pitch theta = {float(theta):.6f} rad is at the +-90 deg singularity of eq. (4)"
        )
    cphi, sphi, tth = o.cos(phi), o.sin(phi), o.tan(theta)
    return o.matrix([
        [1.0, sphi * tth, cphi * tth],
        [0.0, cphi, -sphi],
        [0.0, sphi / cth, cphi / cth],
    ])


def eta_dot(eta, nu):
    """eq. (2): [p_dot; Theta_dot] = [R nu1; T nu2]."""
    o = ops_for(eta, nu)
    phi, theta, psi = eta[3], eta[4], eta[5]
    return o.concat([
        rotation_body_to_ned(phi, theta, psi) @ nu[0:3],
        angular_velocity_transform(phi, theta) @ nu[3:6],
    ])
