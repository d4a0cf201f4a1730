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

Per step the work is the condensing (N - 1 small matmuls on ``sqrt(Q)``-scaled stages, each
over the columns not known zero, into views of a buffer kept from step to step; one symmetric
product for Hessian and gradient at once) and OSQP's own update and solve,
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
        nc = nU + 1  # the columns: the free response first, then the inputs' 4 N
        Q = np.tile(q_diag, N)
        Q[-NX:] *= terminal
        D = np.sqrt(Q).reshape(N, NX)  # the recursion runs on sqrt(Q) dx: no scaling after
        self._D = D
        self._Dinv = 1.0 / D
        ratio = D[:, :, None] / np.roll(D, 1, axis=0)[:, None, :]  # D_k A_k D_{k-1}^-1
        self._ratio = ratio
        self._R = np.tile(r_diag, N)
        iu = np.triu_indices(nU)
        order = np.lexsort((iu[0], iu[1]))  # CSC order of the upper triangle
        tri_r, tri_c = iu[0][order], iu[1][order]
        P = sp.csc_matrix((np.ones(len(order)), (tri_r, tri_c)), shape=(nU, nU))
        P.sort_indices()
        self._P_at = (tri_r + 1) * nc + tri_c + 1  # P's values in the flat [f; H] product
        self._Px = np.empty(len(order))
        # G[k]: D_k dx_{k+1} = G[k, :12] @ (1, du), a 13th row the constant 1 of the free
        # response, so each stage is one product of the (12, 13) [D A D^-1, D gap] with the
        # columns not known zero (stage k's inputs 0..k: later inputs do not reach it yet)
        G = np.zeros((N, NX + 1, nc))
        G[:, NX, 0] = 1.0
        self._G = G
        s0, s1, s2 = G.strides
        # stage k's own input block, G[k, :12, 1 + 4k : 5 + 4k], all stages as one view
        self._Gdiag = np.lib.stride_tricks.as_strided(
            G[:, :NX, 1:], shape=(N, NX, NU), strides=(s0 + NU * s2, s1, s2), writeable=True
        )
        Aa = np.empty((N, NX, NX + 1))
        self._Aa_A, self._Aa_gap = Aa[:, :, :NX], Aa[:, :, NX]
        self._G0_gap, self._Aa0_gap = G[0, :NX, 0], Aa[0, :, NX]
        self._G_free = G[:, :NX, 0]
        self._G_inputs = G[:, :NX, 1:]
        # the products of the recursion, as views kept (slicing them anew was 10 us a step)
        self._stages = [
            (Aa[k], G[k - 1, :, : NU * k + 1], G[k, :NX, : NU * k + 1]) for k in range(1, N)
        ]
        self._S = G.reshape(N * (NX + 1), nc)  # the constant rows add only to the (0, 0) entry
        self._Ha = np.empty((nc, nc))
        self._Hdiag = self._Ha.reshape(-1)[nc + 1 :: nc + 1]  # the inputs' diagonal, a view
        self._f = np.empty(nU)
        self._xf = np.empty((N, NX))
        self._e = np.empty((N, NX))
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
        D = self._D
        mm = np.matmul
        np.multiply(A, self._ratio, out=self._Aa_A)
        np.multiply(gaps, D, out=self._Aa_gap)
        np.multiply(B, D[:, :, None], out=self._Gdiag)
        self._G0_gap[:] = self._Aa0_gap  # dx_0 = 0: the first stage is its gap and its input
        for a, g_in, g_out in self._stages:  # D dx_{k+1} = [D A D^-1, D d] (D dx_k, 1) + D B du
            mm(a, g_in, out=g_out)
        xf = self._xf
        xf[:] = self._G_free
        self._G_free += np.multiply(err, D, out=self._e)
        # numpy's symmetric rank-k update for a.T @ a: the Hessian and the gradient at once
        Ha = mm(self._S.T, self._S, out=self._Ha)
        self._Hdiag += self._R
        f = np.multiply(self._R, u_off.ravel(), out=self._f)
        f += Ha[0, 1:]
        s = self._solver
        s.update_data_vec(q=f, l=lb.ravel(), u=ub.ravel())
        s.update_data_mat(P_x=np.take(Ha, self._P_at, out=self._Px), P_i=None, A_x=None, A_i=None)
        s.solve()
        info = s.info
        x = s.solution.x
        ok = info.status_val in _USABLE and bool(np.isfinite(x).all())
        du = x if ok else np.zeros(self.N * NU)
        dx = mm(self._G_inputs, du)
        dx += xf
        dx *= self._Dinv
        return RTISolution(du.reshape(self.N, NU), dx, info.status, ok, int(info.iter))
