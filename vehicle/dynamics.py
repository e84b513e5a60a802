"""Kinetics, paper eq. (5)-(12), with ocean current and the disturbance omega of eq. (5).

    M nu_dot + C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau + omega,
    M = M_RB + M_A, tau = B f, nu_r = nu - nu_c  (Fossen 2011, eq. 10.1 with current)

State x = [eta; nu] (12), input f = thruster forces (N). `state_derivative` is written once
against vehicle.backend: the plant evaluates it on numpy arrays and the NMPC on CasADi symbols.
Choices where the paper is silent or garbled (CG offset, eq. 12, current) are in docs/MODEL.md.
"""

from __future__ import annotations

import numpy as np

from vehicle.backend import ops_for
from vehicle.kinematics import eta_dot, rotation_body_to_ned
from vehicle.params import VehicleParams


def coriolis_times_velocity(mass_matrix: np.ndarray, nu):
    """C(nu) nu for the Coriolis-centripetal matrix of a mass matrix M (eqs. 8-10).

    Uses the velocity-dependent form of Fossen 2011 eq. (3.46) (his `m2c`):
    C = [[0, -S(a)], [-S(a), -S(b)]], a = M11 nu1 + M12 nu2, b = M21 nu1 + M22 nu2, so
    C nu = [nu2 x a; nu1 x a + nu2 x b]. Applied to M_RB it gives eq. (9) (and its CG-offset
    terms); applied to the diagonal M_A it gives eq. (10).
    """
    o = ops_for(nu)
    sym = 0.5 * (mass_matrix + mass_matrix.T)
    nu1, nu2 = nu[0:3], nu[3:6]
    a = o.const(sym[0:3, 0:3]) @ nu1 + o.const(sym[0:3, 3:6]) @ nu2
    b = o.const(sym[3:6, 0:3]) @ nu1 + o.const(sym[3:6, 3:6]) @ nu2
    return o.concat([o.cross(nu2, a), o.cross(nu1, a) + o.cross(nu2, b)])


def damping_times_velocity(params: VehicleParams, nu):
    """D(|nu|) nu of eq. (11): linear plus quadratic, diagonal (symmetric vehicle)."""
    o = ops_for(nu)
    hd = params.hydrodynamics
    return (o.const(hd.linear_damping) + o.const(hd.quadratic_damping) * o.abs(nu)) * nu


def restoring_forces(params: VehicleParams, eta):
    """g(eta) of eq. (12), in Fossen's form (2011, eq. 4.6).

    The paper's eq. (12) prints seven rows (the heave row twice) and mixes y_b/z_b in the roll
    row; this is the standard expression it was typeset from.
    """
    o = ops_for(eta)
    rb = params.rigid_body
    W, B = params.weight_n, rb.buoyancy_n
    xg, yg, zg = rb.cg_m
    xb, yb, zb = rb.cb_m
    phi, theta = eta[3], eta[4]
    sphi, cphi, sth, cth = o.sin(phi), o.cos(phi), o.sin(theta), o.cos(theta)
    return o.vector([
        (W - B) * sth,
        -(W - B) * cth * sphi,
        -(W - B) * cth * cphi,
        -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi,
        (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi,
        -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth,
    ])


def state_derivative(x, thrust_n, params: VehicleParams, current_ned_mps=None, disturbance=None):
    """x_dot = f(x, u, omega) of eq. (36)-(37): x = [eta; nu], u = thruster forces (N).

    current_ned_mps: irrotational water current in NED (m/s), taken as constant in NED over a
    step, so its body-frame rate is -omega_b x nu_c (Fossen 2011, eq. 10.9); only the
    hydrodynamic terms (M_A, C_A, D) see the relative velocity nu_r = nu - nu_c.
    disturbance: body-frame wrench omega of eq. (5) (N, N m).
    """
    o = ops_for(x, thrust_n, current_ned_mps, disturbance)
    eta, nu = x[0:6], x[6:12]
    tau = o.const(params.allocation) @ o.const(thrust_n)
    if disturbance is not None:
        tau = tau + o.const(disturbance)
    current = np.zeros(3) if current_ned_mps is None else current_ned_mps
    v_c = rotation_body_to_ned(eta[3], eta[4], eta[5]).T @ o.const(current)
    zero3 = o.const(np.zeros(3))
    nu_c = o.concat([v_c, zero3])
    nu_c_dot = o.concat([-o.cross(nu[3:6], v_c), zero3])
    nu_r = nu - nu_c
    rhs = (tau
           - coriolis_times_velocity(params.rigid_body_mass_matrix, nu)
           - coriolis_times_velocity(params.added_mass_matrix, nu_r)
           - damping_times_velocity(params, nu_r)
           - restoring_forces(params, eta)
           + o.const(params.added_mass_matrix) @ nu_c_dot)
    nu_dot = o.const(params.mass_matrix_inv) @ rhs
    return o.concat([eta_dot(eta, nu), nu_dot])
