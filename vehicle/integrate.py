"""Fixed-step RK4 (paper eq. 38), shared by the plant and the NMPC's discretisation."""

from __future__ import annotations

from collections.abc import Callable


def rk4_step(f: Callable, x, dt: float, substeps: int = 1):
    """Advance x by dt with `substeps` classic RK4 steps of x_dot = f(x).

    Works on numpy arrays and on CasADi symbols alike (only +, * and f are used).
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
