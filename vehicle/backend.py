"""The few array operations the model needs, for numpy arrays and for CasADi symbols.

The vehicle equations are written once (vehicle/kinematics.py, vehicle/dynamics.py) against
this namespace, so the plant integrates them numerically and the NMPC differentiates the very
same expressions symbolically. numpy vectors are 1-D; CasADi vectors are (n, 1) columns.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class NumpyOps:
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tan = staticmethod(np.tan)
    abs = staticmethod(np.abs)
    cross = staticmethod(np.cross)

    @staticmethod
    def matrix(rows) -> np.ndarray:
        return np.array(rows, dtype=float)

    @staticmethod
    def vector(items) -> np.ndarray:
        return np.array(items, dtype=float)

    @staticmethod
    def concat(parts) -> np.ndarray:
        return np.concatenate([np.asarray(p, dtype=float).reshape(-1) for p in parts])

    @staticmethod
    def const(value) -> np.ndarray:
        return np.asarray(value, dtype=float)


class CasadiOps:
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    tan = staticmethod(ca.tan)
    abs = staticmethod(ca.fabs)
    cross = staticmethod(ca.cross)

    @staticmethod
    def matrix(rows):
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])

    @staticmethod
    def vector(items):
        return ca.vertcat(*items)

    @staticmethod
    def concat(parts):
        return ca.vertcat(*[ca.vec(p) if isinstance(p, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(p, float).reshape(-1)) for p in parts])

    @staticmethod
    def const(value):
        if isinstance(value, (ca.SX, ca.MX, ca.DM)):
            return value
        arr = np.asarray(value, dtype=float)
        return ca.DM(arr.reshape(-1, 1) if arr.ndim == 1 else arr)


def ops_for(*values) -> type[NumpyOps] | type[CasadiOps]:
    """CasadiOps if any argument is a CasADi symbol or matrix, else NumpyOps."""
    if any(isinstance(v, (ca.SX, ca.MX, ca.DM)) for v in values):
        return CasadiOps
    return NumpyOps
