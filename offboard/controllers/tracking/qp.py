"""The tracking MPC's QP, built once and updated in place each step (OSQP's MPC pattern).

Both forms solve the same problem over N stages of the LTV error model

    min  sum_k |x_{k+1}|^2_Q (Q x terminal_factor at the last stage) + |u_k|^2_R
    s.t. x_{k+1} = Ad_k x_k + Bd_k u_k + c_k,   lb <= u <= ub   (x_0 given)

- ``CondensedQP``: the states are eliminated, the 4 N inputs are the only variables; the
  Hessian is dense (80 x 80 for N = 20) and its values change every step (``Px``).
- ``SparseQP``: states and inputs are variables; the constraint matrix keeps a fixed
  sparsity pattern and only its values change (``Ax``).

Both set OSQP ``scaling=0``: no matrix re-scaling on every value update (measured 35 %
faster here). The condensed form is a box-constrained dense QP that any QP solver takes: its
backend is the config's ``solver`` (``solvers.py``; OSQP by default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from .solvers import OSQP_USABLE, OSQPBackend, OSQPRowsBackend, make_backend

NX, NU = 12, 4
H_GROUP = 4  # stages per column group of the upper-triangle Hessian (measured: 4-5 fastest)


@dataclass(frozen=True)
class QPResult:
    x: np.ndarray  # the solver's primal solution (states first in the sparse form)
    status: str  # OSQP's status text ("solved", "maximum iterations reached", ...)
    ok: bool  # usable: solved (or inexact / capped) and finite
    n_states: int  # index of the first input in x

    @property
    def inputs(self) -> np.ndarray:
        return self.x[self.n_states :]

    def failed(self, status: str) -> QPResult:
        """The same numbers reported as a failure (see offboard.controllers.faults)."""
        return QPResult(self.x, status, False, self.n_states)


def _result(res, n_states: int) -> QPResult:
    ok = res.info.status_val in OSQP_USABLE and bool(np.all(np.isfinite(res.x)))
    return QPResult(res.x, res.info.status, ok, n_states)


def _weights(q_diag: np.ndarray, r_diag: np.ndarray, terminal: float, N: int):
    Q = np.tile(q_diag, N)
    Q[-NX:] *= terminal
    return Q, np.tile(r_diag, N)


class CondensedQP:
    """``solver``: the backend's name (``solvers.BACKENDS``); ``settings``: its options."""

    def __init__(
        self,
        q_diag: np.ndarray,
        r_diag: np.ndarray,
        terminal: float,
        N: int,
        solver: str = "osqp",
        **settings,
    ):
        self.N = N
        nU = N * NU
        self.nv = nU
        self._Qbar, self._Rbar = _weights(q_diag, r_diag, terminal, N)
        # the stages' responses to the inputs, in a ring of 2 N stages (see condense): the
        # horizon from ring stage o is the view ``_ring[o : o + N, :, NU o : NU (o + N)]``
        self._ring = np.zeros((2 * N, NX, 2 * nU))
        self._off: int | None = None  # the last horizon's ring stage (None: none yet)
        self._Ad_prev = np.empty((N, NX, NX))  # the last horizon's stages
        self._Bd_prev = np.empty((N, NX, NU))
        self._Gam = self._ring[:N, :, :nU]
        self._G = self._Gam  # the last horizon's (a view)
        self._xf = np.empty((N, NX))  # and their free response (x0, c)
        bk = np.arange(N)[:, None]
        self._bk, self._bc = bk, NU * bk + np.arange(NU)  # where each stage's Bd_k goes
        # per stage k >= 1: its free-response row, and Gam_{k-1} -> Gam_k over the columns of
        # the inputs before stage k (the only nonzero ones of Gam_{k-1}), at ring stage 0
        G = self._Gam
        self._xf_rows = list(self._xf[1:])
        self._G_views = (
            [G[k - 1, :, : NU * k] for k in range(1, N)],
            [G[k, :, : NU * k] for k in range(1, N)],
        )
        self._QG = np.zeros((N * NX, nU))  # zero where Gam is (earlier stages, later inputs)
        self._diag = np.s_[:: nU + 1]  # the diagonal of the flat (nU x nU) Hessian
        # the Hessian's upper triangle in column groups of H_GROUP stages (see condense)
        self._groups = [(b, min(b + H_GROUP, N)) for b in range(0, N, H_GROUP)]
        self.backend = make_backend(solver, nU, **settings)
        self._settings = settings
        self._rows_backend: OSQPRowsBackend | None = None  # made at the first rows

    def reset(self) -> None:
        """Nothing to forget: the warm start carries over, as it always did."""

    def solve(
        self,
        Ad: np.ndarray,
        Bd: np.ndarray,
        dx0: np.ndarray,
        cdist: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        lag: np.ndarray | None = None,
        rows: tuple | None = None,
    ) -> QPResult:
        """``Ad`` (N, 12, 12), ``Bd`` (N, 12, 4), ``cdist`` (N, 12) of the stages from now.
        ``rows``: ``(Ew, Eu, lo, hi)`` per-stage rows on state and input (``stage_rows``;
        the OSQP backend only, without ``lag``; otherwise left out).
        ``lag`` (N, N): the inputs reach the stages through it (``e_k = sum_j lag[k, j] u_j``
        per input channel: a motor lag, ``adaptive.py``); None = directly."""
        H, f = self.condense(Ad, Bd, dx0, cdist, lag)
        if rows is not None and lag is None and isinstance(self.backend, OSQPBackend):
            C, rl, ru = self.stage_rows(dx0, *rows)
            if self._rows_backend is None:
                self._rows_backend = OSQPRowsBackend(self.nv, len(rl), **self._settings)
            sol = self._rows_backend.solve(H, f, lb, ub, C, rl, ru)
        else:
            sol = self.backend.solve(H, f, lb, ub)
        return QPResult(sol.x, sol.status, sol.ok, 0)

    def stage_rows(self, dx0, Ew, Eu, lo, hi):
        """Rows ``lo_k <= Ew x_k + Eu u_k <= hi_k`` per stage on the state at the stage's
        start (``x_0 = dx0``, later the predicted) and its input, after ``condense``: as rows
        on the stacked inputs ``(C, rl, ru)``. ``Ew`` (r x 12), ``Eu`` (r x 4), ``lo``/``hi``
        (N x r)."""
        N, nr = self.N, Ew.shape[0]
        G, xf = np.ascontiguousarray(self._G), self._xf  # einsum: the layout it always had
        C = np.zeros((N, nr, self.nv))
        off = np.empty((N, nr))
        off[0] = Ew @ dx0
        C[1:] = np.einsum("ri,kin->krn", Ew, G[: N - 1])
        off[1:] = xf[: N - 1] @ Ew.T
        C[self._bk, :, self._bc] = np.broadcast_to(Eu.T, (N, NU, nr))
        return C.reshape(N * nr, -1), (lo - off).ravel(), (hi - off).ravel()

    def _gam(self, Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
        """The stages' responses to the inputs, ``Gam_k = Ad_k Gam_{k-1}`` with ``Bd_k`` in the
        columns of input k, (N, 12, 4 N), a view into the ring.

        Entry (stage k, input i) is the chain ``Ad_k ... Ad_{i+1} Bd_i``: it depends on the
        stages only, not on where the horizon starts. When this horizon is the last one moved
        on by one stage (its stages 0..N-2 are the last one's 1..N-1, bit for bit: the MPC's
        next step on the same reference chunk), all but its last stage are already there, one
        ring stage on and NU columns on: the view moves diagonally, one matmul makes the last
        stage (instead of N - 1 of them; each element is the same dot product of the same
        numbers, so the same bits). Otherwise (first step, new chunk, stages changed by the
        adaptation's drag) all are made at ring stage 0."""
        N, o = self.N, self._off
        A_prev, B_prev = self._Ad_prev, self._Bd_prev
        shift = (  # bytes: the bits compared (and cheaper than numpy's == and all)
            o is not None
            and o < N
            and Ad[:-1].tobytes() == A_prev[1:].tobytes()
            and Bd[:-1].tobytes() == B_prev[1:].tobytes()
        )
        self._off = None  # until the ring holds this horizon (an error leaves nothing stale)
        np.copyto(A_prev, Ad)
        np.copyto(B_prev, Bd)
        if shift:
            o += 1
            G = self._ring[o : o + N, :, NU * o : NU * (o + N)]
            c = NU * (N - 1)
            G[N - 1, :, c:] = Bd[N - 1]
            np.matmul(Ad[N - 1], G[N - 2, :, :c], G[N - 1, :, :c])
        else:
            o, G = 0, self._Gam
            G[self._bk, :, self._bc] = Bd.transpose(0, 2, 1)
            mm = np.matmul
            for A, g_prev, g in zip(Ad[1:], *self._G_views):
                mm(A, g_prev, g)
        self._off, self._G = o, G
        return G

    def condense(
        self,
        Ad: np.ndarray,
        Bd: np.ndarray,
        dx0: np.ndarray,
        cdist: np.ndarray,
        lag: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Hessian ``H = Gam' Q Gam + R`` and gradient ``f = (Q Gam)' x_free`` of the
        inputs, with ``x = x_free + Gam u`` the stacked states (``solve``'s arguments).

        Per stage one small matmul for the inputs' columns (``Gam_k = Ad_k Gam_{k-1}``,
        ``_gam``: on the MPC's next step only the last stage's) and one for the free
        response; the columns of later inputs are zero and are neither multiplied nor written
        (``Bd_k`` is placed in its own columns, which no product touches). Per element these
        are the dot products of the full products in the same order, so the same bits (the
        free response stays a matrix-vector product of its own: as a column of the matmul its
        rounding differs).

        For OSQP, which reads only the upper triangle, ``H`` is only that: per group of
        ``H_GROUP`` stages' inputs the rows of ``Gam`` from the group's first stage on (the
        earlier ones are zero in those columns) times the columns up to the group's last: a
        third of the full product's multiplications, the same bits where it is written (tested
        on recorded QPs); below the groups' diagonal blocks it stays zero. Other backends get
        the full ``H``."""
        N = self.N
        G = self._gam(Ad, Bd)
        xf = self._xf
        dot, add = np.dot, np.add
        x = dot(Ad[0], dx0, out=xf[0])
        add(x, cdist[0], x)
        # x_{k+1} = Ad_k x_k + c_k (the free response); the rows' views are made once. Through
        # np.dot: the same BLAS gemv as matmul's, with less overhead per call
        for A, c, xk in zip(Ad[1:], cdist[1:], self._xf_rows):
            x = dot(A, x, out=xk)
            add(x, c, x)
        Gs = G.reshape(N * NX, -1)
        if lag is not None:  # einsum on the contiguous layout it always had
            G = np.ascontiguousarray(G)
            Gs = np.einsum("ajn,jk->akn", G.reshape(N * NX, N, NU), lag).reshape(N * NX, -1)
            QG = self._Qbar[:, None] * Gs
            H = Gs.T @ QG
        elif isinstance(self.backend, OSQPBackend):  # it reads the upper triangle only
            QG, H = self._QG, np.zeros((self.nv, self.nv))
            Q = self._Qbar[:, None]
            for b0, b1 in self._groups:  # inputs of stages b0..b1-1: rows of stages >= b0
                r, c0, c1 = NX * b0, NU * b0, NU * b1
                np.multiply(Q[r:], Gs[r:, c0:c1], out=QG[r:, c0:c1])
                np.matmul(Gs[r:, :c1].T, QG[r:, c0:c1], out=H[:c1, c0:c1])
        else:  # the buffer: no allocation (same products, same bits)
            QG = np.multiply(self._Qbar[:, None], Gs, out=self._QG)
            H = Gs.T @ QG
        H.reshape(-1)[self._diag] += self._Rbar
        return H, QG.T @ xf.reshape(-1)


class SparseQP:
    def __init__(self, q_diag: np.ndarray, r_diag: np.ndarray, terminal: float, N: int):
        self.N = N
        nxv, nuv = N * NX, N * NU
        self.nv = nxv + nuv
        Q, R = _weights(q_diag, r_diag, terminal, N)
        P = sp.diags(np.concatenate([Q, R]), format="csc")
        # Equality rows k = 0..N-1: x_{k+1} - Ad_k x_k - Bd_k u_k = c_k (x_0 known -> rhs).
        # Values are encoded as 1-based positions into the per-step value vector so the
        # CSC order of the data can be recovered once (fixed sparsity, values change).
        rows, cols, keys = [], [], []
        nAd = (N - 1) * NX * NX
        for k in range(N):
            for i in range(NX):
                rows.append(k * NX + i), cols.append(k * NX + i), keys.append(-1)  # identity
            if k >= 1:
                for i in range(NX):
                    for j in range(NX):
                        rows.append(k * NX + i), cols.append((k - 1) * NX + j)
                        keys.append((k - 1) * NX * NX + i * NX + j)
            for i in range(NX):
                for j in range(NU):
                    rows.append(k * NX + i), cols.append(nxv + k * NU + j)
                    keys.append(nAd + k * NX * NU + i * NU + j)
        for k in range(nuv):  # input bounds
            rows.append(nxv + k), cols.append(nxv + k), keys.append(-1)
        keys = np.array(keys)
        data = np.where(keys < 0, 1.0, keys + 2.0)  # all nonzero placeholders
        M = sp.csc_matrix((data, (rows, cols)), shape=(nxv + nuv, self.nv))
        M.sort_indices()
        d = M.data
        self._const_mask = d == 1.0
        self._perm = (d[~self._const_mask] - 2.0).astype(int)
        self._Adata = d.copy()
        lo = np.zeros(nxv + nuv)
        hi = np.zeros(nxv + nuv)
        lo[nxv:], hi[nxv:] = -1.0, 1.0
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=P,
            q=np.zeros(self.nv),
            A=M,
            l=lo,
            u=hi,
            eps_abs=1e-3,
            eps_rel=1e-3,
            scaling=0,
            max_iter=200,
            warm_starting=True,
            polishing=False,
            verbose=False,
            check_termination=10,
        )
        self._l, self._u = lo, hi

    def reset(self) -> None:
        """Nothing to forget: the warm start carries over, as it always did."""

    def solve(
        self,
        Ad: np.ndarray,
        Bd: np.ndarray,
        dx0: np.ndarray,
        cdist: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        lag: np.ndarray | None = None,
        rows: tuple | None = None,
    ) -> QPResult:
        """As ``CondensedQP.solve``; a ``lag`` map and ``rows`` are not modelled in this form
        (the adaptation's motor lag and the rates allocator rows need ``qp_form: condensed``)."""
        N = self.N
        vals = np.concatenate([-Ad[1:N].ravel(), -Bd[0:N].ravel()])
        self._Adata[~self._const_mask] = vals[self._perm]
        lo, hi = self._l, self._u
        nxv = N * NX
        rhs = cdist.copy()
        rhs[0] += Ad[0] @ dx0
        lo[:nxv] = hi[:nxv] = rhs.ravel()
        lo[nxv:], hi[nxv:] = lb, ub
        self._solver.update(Ax=self._Adata, l=lo, u=hi)
        return _result(self._solver.solve(raise_error=False), nxv)


def make_qp(
    form: str,
    q_diag: np.ndarray,
    r_diag: np.ndarray,
    terminal: float,
    N: int,
    solver: str = "osqp",
) -> CondensedQP | SparseQP:
    """``form``: ``condensed`` or ``sparse`` (the config's ``qp_form``); ``solver``: the
    condensed form's backend (the sparse form is OSQP's only: the config refuses others)."""
    if form == "sparse":
        return SparseQP(q_diag, r_diag, terminal, N)
    return CondensedQP(q_diag, r_diag, terminal, N, solver)
