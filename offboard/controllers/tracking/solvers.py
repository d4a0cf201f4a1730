"""QP backends for the condensed tracking QP: ``min 1/2 u' H u + f' u  s.t.  lb <= u <= ub``.

The condensed form (``qp.CondensedQP``) leaves only box constraints on the 4 N inputs and a
dense Hessian whose values change every step, so any dense or sparse QP solver can take it.
Each backend is built once (``make_backend``) and reused: data updated in place where the
solver allows it, warm-started from its previous solution where it has a warm start.

- ``osqp`` (default, the project's design): ADMM, the Hessian's upper triangle as CSC values.
- ``daqp``: dual active-set, dense; the box is DAQP's "simple bounds" (no A rows).
- ``proxqp`` (proxsuite): proximal ALM, dense, box constraints native.
- ``piqp``: proximal interior point, dense, box constraints native (no warm start: IPM).
- ``qpalm``: proximal ALM, sparse (the identity as constraint matrix).
- ``clarabel``: interior point, conic: the box is ``[I; -I] u + s = [ub; -lb]``, s >= 0.

Everything but OSQP is an optional dependency (the ``solvers`` extra, ``pyproject.toml``);
asking for one that is not installed is a ``SolverUnavailable`` naming the package.
``tools/bench_solvers.py`` compares them over whole flights (``docs/benchmarks.md``).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from osqp import ext_builtin as ext

# what the MPC accepts from OSQP: an inexact or iteration-capped solution is still a usable plan
OSQP_USABLE = (
    osqp.SolverStatus.OSQP_SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
)

# the tracking controller's OSQP settings (the values the project has always flown)
OSQP_DEFAULTS = dict(
    eps_abs=1e-3,
    eps_rel=1e-3,
    scaling=0,  # no re-scaling on every value update (measured 35 % faster here)
    max_iter=200,
    warm_starting=True,
    polishing=False,
    check_termination=5,
    adaptive_rho=True,
)


# the settings OSQPBackend accepts (osqp.ext_builtin.OSQPSettings' fields)
OSQP_SETTINGS = frozenset(k for k in dir(ext.OSQPSettings) if not k.startswith("_"))


class SolverUnavailable(RuntimeError):
    """The configured backend's Python package is not installed."""


@dataclass(frozen=True)
class Solution:
    x: np.ndarray
    status: str
    ok: bool  # usable: solved (or, for OSQP, inexact / capped) and finite


def finite(x: np.ndarray) -> bool:
    """``np.all(np.isfinite(x))`` for a short vector, without numpy's reduction overhead."""
    return all(map(math.isfinite, x.tolist()))


def _require(module: str, package: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise SolverUnavailable(
            f"QP solver package {package!r} is not installed (pip install '.[solvers]')"
        ) from e


def _upper_triangle(n: int):
    """Rows and columns of an n x n upper triangle in CSC order (column, then row) and the
    structurally full upper-triangular P that OSQP is set up with (values updated each step)."""
    iu = np.triu_indices(n)
    order = np.lexsort((iu[0], iu[1]))
    r, c = iu[0][order], iu[1][order]
    P = sp.csc_matrix((np.ones(len(order)), (r, c)), shape=(n, n))
    P.sort_indices()
    return r, c, P


def _osqp_settings(settings: dict):
    """The project's OSQP defaults under the caller's settings, as the merged dict and as the
    extension's settings object; an unknown key is a ValueError naming it."""
    opts = {**OSQP_DEFAULTS, **settings, "verbose": False}
    st = ext.OSQPSettings()
    ext.osqp_set_default_settings(st)
    for key, value in opts.items():
        if key not in OSQP_SETTINGS:
            raise ValueError(f"unknown OSQP setting {key!r}")
        setattr(st, key, value)
    return opts, st


class OSQPBackend:
    """OSQP on the full upper triangle (structurally dense, fixed pattern: values updated).

    Drives OSQP's extension solver (``osqp.ext_builtin.OSQPSolver``, what ``osqp.OSQP`` wraps)
    directly: the wrapper's ``update`` clamps the bounds to OSQP_INFTY (ours are finite) and
    keeps a derivative cache, its ``solve`` copies every info field into a namespace; that was
    37 us of a 165 us update + solve (measured, 80 variables). Same calls in the same order,
    so the same iterates bit for bit."""

    name = "osqp"

    def __init__(self, n: int, **settings):
        self._r, self._c, P = _upper_triangle(n)
        A = sp.identity(n, format="csc")
        opts, st = _osqp_settings(settings)
        self.settings = st
        ones = np.ones(n)
        self._solver = ext.OSQPSolver(ext.CSC(P), 0 * ones, ext.CSC(A), -ones, ones, n, n, st)
        self._warm = bool(opts["warm_starting"])
        self._zero = np.zeros(n)
        self._tri = self._r * n + self._c  # the upper triangle's flat indices, CSC order
        self._Px = np.empty(len(self._tri))

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        s = self._solver
        s.update_data_vec(q=f, l=lb, u=ub)
        # one gather into a buffer (OSQP copies it): the 2-D fancy index was 10 us
        np.take(H.reshape(-1), self._tri, out=self._Px)
        s.update_data_mat(P_x=self._Px, P_i=None, A_x=None, A_i=None)
        if not self._warm:  # OSQP keeps its iterate otherwise; cold = from zero every step
            s.warm_start(self._zero, self._zero)
        s.solve()
        info = s.info
        x = s.solution.x  # a fresh array (the solver's own memory is not exposed)
        ok = info.status_val in OSQP_USABLE and finite(x)
        return Solution(x, info.status, ok)


class OSQPRowsBackend:
    """OSQP with ``m`` general rows below the box: ``lb <= u <= ub``, ``rl <= C u <= ru``
    (``C`` m x n, structurally dense: its values updated each step with the Hessian's, one
    factorization as before). The tracking MPC's rates mode puts the vehicle allocator's
    motor range there (``mpc.TrackingMPC._allocator_rows``)."""

    name = "osqp"

    def __init__(self, n: int, m: int, **settings):
        self._r, self._c, P = _upper_triangle(n)
        # [I; C] in CSC: per column its identity entry, then the m rows of C
        A = sp.vstack([sp.identity(n), sp.csc_matrix(np.ones((m, n)))], format="csc")
        A.sort_indices()
        opts, st = _osqp_settings(settings)
        self.settings = st
        ones = np.ones(n + m)
        self._solver = ext.OSQPSolver(
            ext.CSC(P), np.zeros(n), ext.CSC(A), -ones, ones, n + m, n, st
        )
        self._warm = bool(opts["warm_starting"])
        self._zero_x, self._zero_y = np.zeros(n), np.zeros(n + m)
        self._tri = self._r * n + self._c
        self._Px = np.empty(len(self._tri))
        self._Ax = np.empty(n * (m + 1))
        self._Ax_I = np.arange(n) * (m + 1)  # each column's identity entry
        self._Ax_C = (self._Ax_I[:, None] + 1 + np.arange(m)[None, :]).ravel()
        self._Ax[self._Ax_I] = 1.0
        self._l, self._u = np.empty(n + m), np.empty(n + m)
        self.n, self.m = n, m

    def solve(self, H, f, lb, ub, C, rl, ru) -> Solution:
        s = self._solver
        n = self.n
        self._l[:n], self._l[n:] = lb, rl
        self._u[:n], self._u[n:] = ub, ru
        s.update_data_vec(q=f, l=self._l, u=self._u)
        np.take(H.reshape(-1), self._tri, out=self._Px)
        self._Ax[self._Ax_C] = C.T.ravel()  # CSC: column by column
        s.update_data_mat(P_x=self._Px, P_i=None, A_x=self._Ax, A_i=None)
        if not self._warm:
            s.warm_start(self._zero_x, self._zero_y)
        s.solve()
        info = s.info
        x = s.solution.x
        ok = info.status_val in OSQP_USABLE and finite(x)
        return Solution(x, info.status, ok)


class DAQPBackend:
    """``daqp.Model``: the workspace allocated once; the previous solution's active set is the
    warm start (``primal_start``)."""

    name = "daqp"

    def __init__(self, n: int, primal_tol: float = 1e-6, iter_limit: int = 1000):
        self._daqp = _require("daqp", "daqp")
        self._n = n
        self._A = np.zeros((0, n))
        self._model = None
        self._settings = dict(primal_tol=primal_tol, iter_limit=iter_limit)
        self._sense = np.zeros(n, dtype=np.int32)

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        if self._model is None:
            self._model = self._daqp.Model()
            self._model.setup(H, f, self._A, ub, lb, self._sense)
            self._model.settings = self._settings
        else:
            self._model.update(H=H, f=f, bupper=ub, blower=lb)
        x, _fval, flag, _info = self._model.solve()
        x = np.asarray(x)
        return Solution(x, f"exitflag {flag}", flag in (1, 2) and finite(x))


class ProxQPBackend:
    """proxsuite's dense ProxQP with native box constraints, warm-started from its last result."""

    name = "proxqp"

    def __init__(self, n: int, eps_abs: float = 1e-8):
        px = _require("proxsuite", "proxsuite").proxqp
        self._qp = px.dense.QP(n, 0, 0, True)
        self._qp.settings.eps_abs = eps_abs
        self._qp.settings.eps_rel = 0.0
        self._qp.settings.verbose = False
        self._qp.settings.initial_guess = px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._solved = px.QPSolverOutput.PROXQP_SOLVED
        self._ready = False

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        qp = self._qp
        if not self._ready:
            qp.init(H, f, None, None, None, None, None, lb, ub)
            self._ready = True
        else:
            qp.update(H=H, g=f, l_box=lb, u_box=ub)
        qp.solve()
        r = qp.results
        x = np.array(r.x)
        return Solution(x, str(r.info.status), r.info.status == self._solved and finite(x))


class PIQPBackend:
    """PIQP's dense solver with native bounds (an interior point: no warm start)."""

    name = "piqp"

    def __init__(self, n: int, eps_abs: float = 1e-9, eps_rel: float = 1e-10):
        self._piqp = _require("piqp", "piqp")
        self._s = self._piqp.DenseSolver()
        self._s.settings.eps_abs = eps_abs
        self._s.settings.eps_rel = eps_rel
        self._s.settings.verbose = False
        self._ready = False

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        Hf = np.asfortranarray(H)
        if not self._ready:
            self._s.setup(Hf, f, x_l=lb, x_u=ub)
            self._ready = True
        else:
            self._s.update(P=Hf, c=f, x_l=lb, x_u=ub)
        status = self._s.solve()
        x = np.array(self._s.result.x)
        return Solution(x, str(status), status == self._piqp.PIQP_SOLVED and finite(x))


class QPALMBackend:
    """QPALM (sparse), the Hessian's upper triangle and A = I; warm-started (x, y)."""

    name = "qpalm"

    def __init__(self, n: int, eps_abs: float = 1e-7, eps_rel: float = 1e-7):
        self._q = _require("qpalm", "qpalm")
        iu = np.triu_indices(n)
        order = np.lexsort((iu[0], iu[1]))
        self._r, self._c = iu[0][order], iu[1][order]
        self._n = n
        st = self._q.Settings()
        st.eps_abs, st.eps_rel, st.verbose = eps_abs, eps_rel, 0
        self._settings = st
        self._solver = None
        self._Ax = np.ones(n)

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        q, n = self._q, self._n
        if self._solver is None:
            data = q.Data(n, n)
            data.Q = sp.csc_matrix((H[self._r, self._c], (self._r, self._c)), shape=(n, n))
            data.A = sp.identity(n, format="csc")
            data.q, data.bmin, data.bmax = f, lb, ub
            self._solver = q.Solver(data, self._settings)
        else:
            s = self._solver
            s.update_Q_A(H[self._r, self._c], self._Ax)
            s.update_q(f)
            s.update_bounds(lb, ub)
            s.warm_start(self._x, self._y)
        s = self._solver
        s.solve()
        self._x, self._y = np.array(s.solution.x), np.array(s.solution.y)
        ok = s.info.status_val == q.Info.SOLVED and finite(self._x)
        return Solution(self._x, str(s.info.status), ok)


class ClarabelBackend:
    """Clarabel (interior point, no warm start): the box as a nonnegative cone of 2 n rows;
    data updated in place (``update``) after the first setup."""

    name = "clarabel"

    def __init__(self, n: int, tol: float = 1e-10):
        self._cl = _require("clarabel", "clarabel")
        iu = np.triu_indices(n)
        order = np.lexsort((iu[0], iu[1]))
        self._r, self._c = iu[0][order], iu[1][order]
        self._n = n
        self._A = sp.vstack([sp.identity(n), -sp.identity(n)], format="csc")
        st = self._cl.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False  # data updates need the problem unchanged in shape
        st.max_threads = 1  # one core is the controller's (as the one BLAS thread)
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = tol
        self._settings = st
        self._solver = None

    def solve(self, H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Solution:
        cl, n = self._cl, self._n
        b = np.concatenate([ub, -lb])
        Pv = H[self._r, self._c]
        if self._solver is None:
            P = sp.csc_matrix((Pv, (self._r, self._c)), shape=(n, n))
            cones = [cl.NonnegativeConeT(2 * n)]
            self._solver = cl.DefaultSolver(P, f, self._A, b, cones, self._settings)
        else:
            self._solver.update(P=Pv, q=f, b=b)
        sol = self._solver.solve()
        x = np.array(sol.x)
        ok = sol.status == cl.SolverStatus.Solved and finite(x)
        return Solution(x, str(sol.status), ok)


BACKENDS: dict[str, Callable[..., object]] = {
    "osqp": OSQPBackend,
    "daqp": DAQPBackend,
    "proxqp": ProxQPBackend,
    "piqp": PIQPBackend,
    "qpalm": QPALMBackend,
    "clarabel": ClarabelBackend,
}


def make_backend(name: str, n: int, **settings):
    """The backend ``name`` (a key of ``BACKENDS``) for ``n`` variables; ``settings`` are the
    backend's own keyword options (``OSQPBackend``: any OSQP setting)."""
    try:
        cls = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown QP solver {name!r}: one of {', '.join(BACKENDS)}") from None
    return cls(n, **settings)
