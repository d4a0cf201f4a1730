"""The NMPC's real-time-iteration QP, condensed, built once, values updated each step.

Around the guess (states ``xbar``, inputs ``ubar``: the previous solution shifted one step)
the deviations obey the linearized shooting model

    dx_{k+1} = A_k dx_k + B_k du_k + d_k,   dx_0 = x0 [-] xbar_0 (0 here: xbar_0 = x0)

with ``d_k = F(xbar_k, ubar_k) [-] xbar_{k+1}`` the gaps of the guess. The cost is the tracking
MPC's, taken at the guess plus the deviation:

    sum_k |e_{k+1} + dx_{k+1}|^2_Q  (Q x terminal at the last stage)  +  |o_k + du_k|^2_R

with ``e`` the guess's error against the reference and ``o`` its inputs' offset from the
feedforward (normalized). The states are eliminated (``dx = xf + Gam du``): the 4 N inputs are
the only variables, their bounds the only constraints (an identity: fixed sparsity; the dense
Hessian's values change), as ``tracking.qp.CondensedQP`` does. OSQP warm starts from the
previous step's primal and dual solution.

Per step the work is the condensing (N small matmuls into a buffer kept from step to step,
one symmetric product for Hessian and gradient at once) and OSQP's own update and solve,
driven through its extension solver (``osqp.ext_builtin.OSQPSolver``, what ``osqp.OSQP``
wraps; as ``tracking.solvers.OSQPBackend``): the wrapper's bound clamping, derivative cache
and info namespace were 0.1 ms of a 1 ms step (cProfile, CPU clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from osqp import ext_builtin as ext

from ..tracking.qp import NU, NX

# an inexact or iteration-capped solution is still a usable plan (as the tracking MPC's)
_USABLE = (
    osqp.SolverStatus.OSQP_SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
)


@dataclass(frozen=True)
class RTISolution:
    du: np.ndarray  # (N, 4) normalized input deviations
    dx: np.ndarray  # (N, 12) state deviations at stages 1..N
    status: str
    ok: bool
    iterations: int


class CondensedRTI:
    def __init__(
        self,
        q_diag: np.ndarray,
        r_diag: np.ndarray,
        terminal: float,
        N: int,
        eps: float = 1e-3,
        max_iter: int = 200,
    ):
        self.N = N
        nU = N * NU
        Q = np.tile(q_diag, N)
        Q[-NX:] *= terminal
        self._sqrtQ = np.sqrt(Q)
        self._R = np.tile(r_diag, N)
        iu = np.triu_indices(nU)
        order = np.lexsort((iu[0], iu[1]))  # CSC order of the upper triangle
        self._tri_r, self._tri_c = iu[0][order], iu[1][order]
        P = sp.csc_matrix((np.ones(len(order)), (self._tri_r, self._tri_c)), shape=(nU, nU))
        P.sort_indices()
        self._Gam = np.zeros((N, NX, nU + 1))
        self._E = np.zeros((N, NX, nU + 1))  # only the blocks below are ever written
        self._bk = np.arange(N)[:, None]
        self._bc = NU * self._bk + np.arange(NU)
        self._S = np.empty((N * NX, nU + 1))
        self._Ha = np.empty((nU + 1, nU + 1))
        self._diag = np.diag_indices(nU)
        st = ext.OSQPSettings()
        ext.osqp_set_default_settings(st)
        for key, value in (
            ("eps_abs", eps),
            ("eps_rel", eps),
            ("scaling", 0),
            ("max_iter", max_iter),
            ("warm_starting", True),
            ("polishing", False),
            ("verbose", False),
            ("check_termination", 5),
        ):
            setattr(st, key, value)
        ones = np.ones(nU)
        self._solver = ext.OSQPSolver(
            ext.CSC(P), 0 * ones, ext.CSC(sp.identity(nU, format="csc")), -ones, ones, nU, nU, st
        )

    def reset(self) -> None:
        """Nothing to forget: the warm start carries over (the guess is the controller's)."""

    def solve(
        self,
        A: np.ndarray,
        B: np.ndarray,
        gaps: np.ndarray,
        err: np.ndarray,
        u_off: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RTISolution:
        """``A`` (N, 12, 12), ``B`` (N, 12, 4), ``gaps`` and ``err`` (N, 12), ``u_off``,
        ``lb``, ``ub`` (N, 4), all of the stages from now."""
        N = self.N
        nU = N * NU
        G = self._Gam  # the last column carries the free response of the gaps
        E = self._E  # what each stage adds: its B_k in its own columns, its gap in the last
        E[self._bk, :, self._bc] = B.transpose(0, 2, 1)
        E[:, :, nU] = gaps
        G[0] = E[0]
        mm = np.matmul
        for k in range(1, N):  # dx_{k+1} = A_k dx_k + B_k du_k + d_k, dx_0 = 0
            mm(A[k], G[k - 1], out=G[k])
            G[k] += E[k]
        Gs = G.reshape(N * NX, nU + 1)
        xf = Gs[:, nU].copy()
        Gs[:, nU] += err.ravel()
        S = np.multiply(self._sqrtQ[:, None], Gs, out=self._S)
        # numpy's symmetric rank-k update for a.T @ a: the Hessian and the gradient at once
        Ha = np.matmul(S.T, S, out=self._Ha)
        H = Ha[:nU, :nU]
        H[self._diag] += self._R
        f = Ha[:nU, nU] + self._R * u_off.ravel()
        s = self._solver
        s.update_data_vec(q=f, l=lb.ravel(), u=ub.ravel())
        s.update_data_mat(P_x=H[self._tri_r, self._tri_c], P_i=None, A_x=None, A_i=None)
        s.solve()
        info = s.info
        x = s.solution.x
        ok = info.status_val in _USABLE and bool(np.all(np.isfinite(x)))
        du = x if ok else np.zeros(N * NU)
        dx = (xf + Gs[:, :nU] @ du).reshape(N, NX)
        return RTISolution(du.reshape(N, NU), dx, info.status, ok, int(info.iter))
