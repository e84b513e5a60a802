"""The NMPC's optimal control problem (paper eqs. 38-43), built once from the shared model.

Multiple shooting over N prediction steps of length dt (eq. 38: RK4 of
`vehicle.dynamics.state_derivative`, the very function the plant integrates, taken
symbolically into CasADi). Decision vector

    z = [x_1; ...; x_N; u_0; ...; u_{N-1}]          (12 N + 8 N values, x_0 = the measured state)

Cost (eq. 40, squared weighted norms): sum_k |x_k - xr_k|^2_Q + |u_k - ur|^2_R with
Q = diag(w1, w2), plus the terminal cost |x_N - xr_N|^2_P (docs/CONTROLLER.md). The residuals are
linear in z, so the Gauss-Newton Hessian is the constant matrix H = blockdiag(Q.., P, R..):
only the dynamics' Jacobian, q and the bounds change from one QP to the next.

QP rows (`A z` between `l` and `u`):
    12 N  linearised dynamics  G(z_lin) z = G(z_lin) z_lin - g(z_lin),   g_k = x_{k+1} - F(x_k, u_k)
     8 N  thrust bounds |u| <= limit (eq. 42)
     m    the bounded state components of x_1..x_N (eq. 43), only those configured finite

`linearise(x0, z_lin, p) -> (A nonzeros in CSC order, rhs of the dynamics rows)` makes ONE call
of one CasADi function for the whole horizon (the one-step function with its Jacobians, mapped
over N); it is compiled to C with gcc -O2 and cached (the key is a hash of the serialised
function, so any change to the model, parameters or settings makes a new library) and called
through ctypes on preallocated buffers. A's sparsity is the structural sparsity of CasADi's
Jacobians. p = [current NED (3); body disturbance wrench (6)].
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from host.controller_config import ControllerConfig
from vehicle.dynamics import restoring_forces, state_derivative
from vehicle.integrate import rk4_step
from vehicle.params import VehicleParams

NX = 12
N_ENV = 9  # current (3) + disturbance (6)


def cache_dir() -> Path:
    """Where compiled functions live: $AUVHIL_CACHE_DIR, else ~/.cache/auvhil/nmpc."""
    env = os.environ.get("AUVHIL_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "auvhil" / "nmpc"


def discrete_model(params: VehicleParams, dt: float, substeps: int = 1) -> ca.Function:
    """F(x, u, p) = x after dt (eq. 38), p = [current NED; disturbance]: SX, from the shared model."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", params.n_thrusters)
    p = ca.SX.sym("p", N_ENV)
    f = lambda xx: state_derivative(xx, u, params, current_ned_mps=p[0:3], disturbance=p[3:9])  # noqa: E731
    return ca.Function("F", [x, u, p], [rk4_step(f, x, dt, substeps)], ["x", "u", "p"], ["x_next"])


def hover_thrust(params: VehicleParams) -> np.ndarray:
    """Thrust holding the level attitude against W - B and the CG/CB moment: B^+ g(0)."""
    g0 = restoring_forces(params, np.zeros(6))
    return np.linalg.lstsq(params.allocation, g0, rcond=None)[0]


@dataclass
class CompiledInfo:
    path: str | None        # shared library, None when running on the SX virtual machine
    compiled_now: bool      # True when this process ran gcc (cold cache)
    build_s: float          # time spent building / loading the function


class HorizonProblem:
    """Sizes, index layout, constant Hessian, sparsity and the linearisation function."""

    def __init__(self, params: VehicleParams, cfg: ControllerConfig) -> None:
        t0 = time.perf_counter()
        self.params, self.cfg = params, cfg
        self.N = N = cfg.horizon
        self.nu = nu = params.n_thrusters
        self.dt = cfg.prediction_step_s
        self.nz = NX * N + nu * N
        self.limit = cfg.thrust_limit_n
        self.F = discrete_model(params, self.dt, cfg.rk4_substeps)
        self.u_hover = hover_thrust(params)
        self.u_ref = self.u_hover.copy() if cfg.thrust_reference == "hover" else np.zeros(nu)

        lo, hi = cfg.state_bounds()
        self.bounded_states = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))
        self.state_lo, self.state_hi = lo, hi
        nb = len(self.bounded_states)
        self.n_dyn, self.n_ubound, self.n_xbound = NX * N, nu * N, nb * N
        self.m = self.n_dyn + self.n_ubound + self.n_xbound

        w1, w2, w3 = cfg.weights(nu)
        self.Q = np.diag(np.concatenate([w1, w2]))
        self.R = np.diag(w3)
        self.P_terminal = self._terminal_weight()
        H = np.zeros((self.nz, self.nz))
        for k in range(N):
            H[self.xs(k + 1), self.xs(k + 1)] = self.P_terminal if k == N - 1 else self.Q
            H[self.us(k), self.us(k)] = self.R
        self.H = H
        # QP scaling (docs/CONTROLLER.md): thrusts enter the QP as f / limit and the thrust-bound
        # rows are divided by the limit, so every variable and row is O(1) and the Hessian's
        # spread is the weights' (w1 : w3 normalised), not w1 : w3 / limit^2.
        self.col_scale = cs = np.concatenate([np.ones(NX * N), np.full(nu * N, self.limit)])
        self.P_scaled_upper = sp.triu(sp.csc_matrix(2.0 * H * np.outer(cs, cs)), format="csc")
        # l, u templates: dynamics rows get the rhs each call, the rest is constant.
        self.l0 = np.empty(self.m)
        self.u0 = np.empty(self.m)
        self.l0[self.n_dyn:self.n_dyn + self.n_ubound] = -1.0   # scaled rows: f / limit in [-1, 1]
        self.u0[self.n_dyn:self.n_dyn + self.n_ubound] = 1.0
        if nb:
            sl = slice(self.n_dyn + self.n_ubound, self.m)
            self.l0[sl] = np.tile(np.maximum(lo[self.bounded_states], -1e20), N)
            self.u0[sl] = np.tile(np.minimum(hi[self.bounded_states], 1e20), N)
        # scale for convergence tests: m, rad, m/s, rad/s for states; thrust / limit for inputs
        self.step_scale = np.concatenate([np.ones(NX * N), np.full(nu * N, 1.0 / self.limit)])
        self._u_ref_tiled = np.tile(self.u_ref, N)

        self._build_symbolic()
        self.compiled = self._load_linearisation()
        self.compiled.build_s = time.perf_counter() - t0

    # --- layout -----------------------------------------------------------------------
    def xs(self, k: int) -> slice:
        """Slice of x_k in z (k = 1..N)."""
        return slice(NX * (k - 1), NX * k)

    def us(self, k: int) -> slice:
        """Slice of u_k in z (k = 0..N-1)."""
        o = NX * self.N
        return slice(o + self.nu * k, o + self.nu * (k + 1))

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(states (N, 12) for x_1..x_N, inputs (N, nu) for u_0..u_{N-1})."""
        o = NX * self.N
        return z[:o].reshape(self.N, NX), z[o:].reshape(self.N, self.nu)

    def join(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(states).reshape(-1), np.asarray(inputs).reshape(-1)])

    # --- pieces -----------------------------------------------------------------------
    def _terminal_weight(self) -> np.ndarray:
        cfg = self.cfg
        if cfg.terminal_cost == "none":
            return self.Q.copy()  # x_N gets the same stage weight as every other step (eq. 40)
        if cfg.terminal_cost == "stage":
            return 2.0 * self.Q
        # Infinite-horizon LQR cost of the model linearised at hover, same Q and R.
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", self.nu)
        p = ca.DM.zeros(N_ENV)
        xn = self.F(x, u, p)
        jac = ca.Function("hover_jacobian", [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
        A, B = (np.array(m) for m in jac(np.zeros(NX), self.u_hover))
        R = self.R if np.all(np.diag(self.R) > 0) else self.R + 1e-9 * np.eye(self.nu)
        P = scipy.linalg.solve_discrete_are(A, B, self.Q, R)
        return 0.5 * (P + P.T)

    def _build_symbolic(self) -> None:
        """One prediction step with its Jacobians: the only generated code (mapped over N)."""
        N, nu = self.N, self.nu
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", nu)
        p = ca.SX.sym("p", N_ENV)
        xn = self.F(x, u, p)
        Jx, Ju = ca.jacobian(xn, x), ca.jacobian(xn, u)
        self.Jx_sparsity, self.Ju_sparsity = Jx.sparsity(), Ju.sparsity()
        # outputs: nonzeros of dF/dx and dF/du (structural, CSC order), d = F - Ju u, Jx x
        self.step = ca.Function("auvhil_nmpc_step", [x, u, p],
                                [ca.vertcat(*Jx.nonzeros()), ca.vertcat(*Ju.nonzeros()),
                                 xn - ca.mtimes(Ju, u), ca.mtimes(Jx, x)],
                                ["x", "u", "p"], ["jx", "ju", "d", "jxx"])
        self.step_horizon = self.step.map("auvhil_nmpc_lin", "serial", N, [], [])
        self._build_pattern()

    def _build_pattern(self) -> None:
        """A's sparsity from CasADi's structural sparsity of the step Jacobians, and where each
        value goes: A_nz = values[perm] with values = [constants; -jx (k >= 1); -ju]."""
        N, nu = self.N, self.nu
        jr, jc = np.asarray(self.Jx_sparsity.get_triplet()[0]), np.asarray(self.Jx_sparsity.get_triplet()[1])
        ur, uc = np.asarray(self.Ju_sparsity.get_triplet()[0]), np.asarray(self.Ju_sparsity.get_triplet()[1])
        self.n_jx, self.n_ju = len(jr), len(ur)
        rows, cols, src = [], [], []
        const_vals = []

        def add_const(r, c, v):
            rows.append(r); cols.append(c); src.append(len(const_vals)); const_vals.append(v)

        for k in range(N):                      # + x_{k+1}
            for i in range(NX):
                add_const(NX * k + i, self.xs(k + 1).start + i, 1.0)
        for j in range(self.n_ubound):          # thrust bounds
            add_const(self.n_dyn + j, NX * N + j, 1.0)
        nb = len(self.bounded_states)
        for k in range(N):                      # state bounds on x_1..x_N
            for j, s_ in enumerate(self.bounded_states):
                add_const(self.n_dyn + self.n_ubound + k * nb + j, self.xs(k + 1).start + int(s_), 1.0)
        n_const = len(const_vals)
        off = n_const
        for k in range(1, N):                   # - dF/dx_k (x_0 is data, not a variable)
            rows.extend(NX * k + jr); cols.extend(self.xs(k).start + jc)
            src.extend(off + (k - 1) * self.n_jx + np.arange(self.n_jx))
        off += (N - 1) * self.n_jx
        for k in range(N):                      # - dF/du_k
            rows.extend(NX * k + ur); cols.extend(self.us(k).start + uc)
            src.extend(off + k * self.n_ju + np.arange(self.n_ju))
        tag = sp.coo_matrix((np.asarray(src, float) + 1.0, (np.asarray(rows), np.asarray(cols))),
                            shape=(self.m, self.nz)).tocsc()
        tag.sort_indices()
        if tag.nnz != len(src):
            raise RuntimeError("QP constraint pattern has duplicate entries")
        self.nnz = tag.nnz
        self._perm = tag.data.astype(np.int64) - 1
        self._a_indices, self._a_indptr = tag.indices.copy(), tag.indptr.copy()
        self._values = np.empty(len(src))
        self._values[:n_const] = const_vals
        self._n_const = n_const
        self.row_scale = np.ones(self.m)
        self.row_scale[self.n_dyn:self.n_dyn + self.n_ubound] = 1.0 / self.limit
        cols_of_nz = np.repeat(np.arange(self.nz), np.diff(self._a_indptr))
        self._nz_scale = self.col_scale[cols_of_nz] * self.row_scale[self._a_indices]

    def A_pattern(self, values: np.ndarray | None = None) -> sp.csc_matrix:
        """The QP's A (CSC) in the fixed structural pattern; values default to the pattern's ones."""
        data = np.ones(self.nnz) if values is None else np.asarray(values, dtype=float)
        return sp.csc_matrix((data, self._a_indices, self._a_indptr), shape=(self.m, self.nz))

    def linearise(self, x0: np.ndarray, z: np.ndarray, env: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A nonzeros in CSC order, rhs of the dynamics rows) at z, for the measured x0."""
        N = self.N
        states, inputs = self.split(z)
        X = self._X
        X[0] = x0
        X[1:] = states[:-1]
        self._U[:] = inputs
        self._P[:] = env
        jx, ju, d, jxx = self._eval()
        v = self._values
        n0 = self._n_const
        n1 = n0 + (N - 1) * self.n_jx
        np.negative(jx[self.n_jx:], out=v[n0:n1])
        np.negative(ju, out=v[n1:])
        rhs = d.copy()
        rhs[NX:] -= jxx[NX:]
        return v[self._perm], rhs

    def linearise_scaled(self, x0: np.ndarray, z: np.ndarray, env: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`linearise` for the scaled QP variables z_s = z / col_scale (rows scaled by row_scale;
        the dynamics rows have scale 1, so rhs is unchanged)."""
        a, rhs = self.linearise(x0, z, env)
        a *= self._nz_scale
        return a, rhs

    def _eval_vm(self):
        out = self.step_horizon(self._X.T, self._U.T, self._P.T)
        return [np.asarray(o).T.reshape(-1) for o in out]

    def _load_linearisation(self) -> CompiledInfo:
        N, nu = self.N, self.nu
        self._X = np.zeros((N, NX))
        self._U = np.zeros((N, nu))
        self._P = np.zeros((N, N_ENV))
        self._eval = self._eval_vm
        if not self.cfg.codegen or shutil.which("gcc") is None:
            return CompiledInfo(None, False, 0.0)
        name = "auvhil_nmpc_lin"
        key = hashlib.sha256((ca.__version__ + f"N={N}" + self.step.serialize()).encode()).hexdigest()[:20]
        directory = cache_dir()
        lib_path = directory / f"{name}_{key}.so"
        compiled_now = False
        if not lib_path.exists():
            try:
                directory.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=directory) as tmp:
                    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                    cg.add(self.step_horizon)
                    cg.generate(tmp + os.sep)
                    out = Path(tmp) / f"{name}.so"
                    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(out),
                                    str(Path(tmp) / f"{name}.c"), "-lm"],
                                   check=True, capture_output=True, timeout=600)
                    os.replace(out, lib_path)  # atomic: a concurrent builder never sees half a file
                compiled_now = True
            except (OSError, subprocess.SubprocessError):
                return CompiledInfo(None, False, 0.0)
        self._bind(lib_path, name)
        return CompiledInfo(str(lib_path), compiled_now, 0.0)

    def _bind(self, lib_path: Path, name: str) -> None:
        """Call the generated C function through ctypes on preallocated numpy buffers."""
        lib = ctypes.CDLL(str(lib_path))
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, f"{name}_work")(*[ctypes.byref(s) for s in sizes])
        n_arg, n_res, n_iw, n_w = (s.value for s in sizes)
        N = self.N
        self._outs = [np.zeros(N * self.n_jx), np.zeros(N * self.n_ju), np.zeros(N * NX), np.zeros(N * NX)]
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        dp = ctypes.POINTER(ctypes.c_double)
        self._arg = (dp * max(n_arg, 3))()
        self._res = (dp * max(n_res, 4))()
        for i, a in enumerate((self._X, self._U, self._P)):
            self._arg[i] = a.ctypes.data_as(dp)
        for i, a in enumerate(self._outs):
            self._res[i] = a.ctypes.data_as(dp)
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        fn.restype = ctypes.c_int
        self._lib, self._fn = lib, fn
        args = (self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, 0)

        def run():
            if fn(*args):
                raise FloatingPointError("generated linearisation returned an error")
            return self._outs

        self._eval = run

    # --- reference --------------------------------------------------------------------
    def reference_vector(self, xref: np.ndarray) -> np.ndarray:
        """z_ref (a new array) from the state reference (N, 12) for x_1..x_N and u_ref for every
        input. The controller calls it once and then rewrites the state part in place."""
        return np.concatenate([np.asarray(xref).reshape(-1), self._u_ref_tiled])
