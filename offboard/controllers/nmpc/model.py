"""The NMPC's prediction model: the full quaternion rigid body, vectorized over the horizon's
shooting nodes, and the manifold operations that join it to the 12-dimensional error state.

Motors (``MotorsModel``): eqs. (1), (2), (7), (8) of the paper as ``simbridge.physics`` has
them (the controller's own copy, never the plant: ``offboard.model`` rule), inputs W^2 held
over the period, classic RK4 with ``substeps`` steps per period; external force (world) and
torque (body) from the observer, thrust scaled by its thrust gain.

Rates: ``rates_model.py`` (the modelled PX4 rate loop), on the same tables.

Error coordinates (as the tracking MPC's): ``dp, dv`` world, ``d_theta = 2 vec(qa^-1 (x) qb)``
body, ``dw`` body; ``boxplus`` is their inverse, ``q (x) (1, d_theta / 2)`` normalized.
"""

from __future__ import annotations

import numpy as np

from simbridge.model.vehicle import VehicleParams


def _product_table() -> np.ndarray:
    """E (16, 4): the Hamilton product as ``(a_j b_k)_jk @ E`` (w, x, y, z)."""
    E = np.zeros((4, 4, 4))
    for j, k, i, sgn in (
        (0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
        (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
        (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
        (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1),
    ):  # fmt: skip
        E[j, k, i] = sgn
    return E.reshape(16, 4)


_E = _product_table()
# q (x) (0, v / 2) as ``(q_j v_k)_jk @ _E_HALF_VEC``: the product table's rows of b's vector part
_E_HALF_VEC = 0.5 * _E.reshape(4, 4, 4)[:, 1:, :].reshape(12, 4)


def qmul_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (n, 4) stacks (w, x, y, z): one outer product, one matmul."""
    return (a[:, :, None] * b[:, None, :]).reshape(len(a), 16) @ _E


def dcm_many(q: np.ndarray) -> np.ndarray:
    """R(q) of an (n, 4) stack: (n, 3, 3), v_ned = R v_frd."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def exp_many(rv: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (n, 3) (rad)."""
    a = np.sqrt(np.einsum("ni,ni->n", rv, rv))
    small = a < 1e-9
    s = np.where(small, 0.5, np.sin(0.5 * a) / np.where(small, 1.0, a))
    return np.column_stack([np.cos(0.5 * a), s[:, None] * rv])


# the stage buffer [p, v, q, w, 1, h_r, W^2, T q] (MotorsModel._stage): ``a`` its q, w, 1
# (columns 6..13), ``b`` from v on (3..22); offsets into b
_NA, _NB = 8, 20
_V, _Q, _W, _ONE, _HR, _U, _TQ = 0, 3, 7, 10, 11, 12, 16

_CONJ = np.array([1.0, -1.0, -1.0, -1.0])
_E_CONJ = (_CONJ[:, None, None] * _E.reshape(4, 4, 4)).reshape(16, 4)  # conj(a) (x) b


def boxminus(xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Error of states ``xa`` (n, 13) against ``xb`` (n, 13) in ``xb``'s tangent: (n, 12)."""
    n = len(xa)
    dq = (xb[:, 6:10, None] * xa[:, None, 6:10]).reshape(n, 16) @ _E_CONJ  # qb^-1 (x) qa
    out = np.empty((n, 12))
    np.subtract(xa[:, 0:6], xb[:, 0:6], out=out[:, 0:6])
    np.subtract(xa[:, 10:13], xb[:, 10:13], out=out[:, 9:12])
    # q and -q: the shorter way (2 vec(dq) with the sign of dq_w)
    np.multiply(dq[:, 1:4], np.copysign(2.0, dq[:, :1]), out=out[:, 6:9])
    return out


def boxplus(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """States ``x`` (n, 13) moved by errors ``d`` (n, 12) of their own tangent:
    ``q (x) (1, d_theta / 2) = q + q (x) (0, d_theta / 2)``, normalized."""
    n = len(x)
    out = np.empty((n, 13))
    np.add(x[:, 0:6], d[:, 0:6], out=out[:, 0:6])
    np.add(x[:, 10:13], d[:, 9:12], out=out[:, 10:13])
    q = out[:, 6:10]
    np.matmul((x[:, 6:10, None] * d[:, None, 6:9]).reshape(n, 12), _E_HALF_VEC, out=q)
    q += x[:, 6:10]
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    return out


class MotorsModel:
    """One period of the rigid body under held W^2 per motor, RK4 in ``substeps`` steps."""

    def __init__(self, p: VehicleParams, period_s: float, substeps: int = 1):
        self.h = period_s / substeps
        self.substeps = substeps
        self.G = np.asarray(p.mixer)
        self.spins = np.asarray(p.spins, float)
        self.Jr = p.rotor_inertia_kg_m2
        self.m = p.mass_kg
        self.g = p.gravity_m_s2
        self.I = np.asarray(p.inertia_kg_m2, float)
        self.kt = np.asarray(p.drag_translational_N_s_m, float)
        self.kr = np.asarray(p.drag_rotational_N_m_s, float)
        ix, iy, iz = self.I
        self._gyro_k = np.array([iy - iz, iz - ix, ix - iy])
        self._inv_I = 1.0 / self.I
        self.w2max = p.omega_max_rad_s**2
        self._G_I = (self.G[1:4] * self._inv_I[:, None]).T  # W^2 -> angular acceleration
        self._Jr_spins = self.Jr * self.spins
        self._G0 = self.G[0].copy()
        self._M = self._feature_map()
        self._c = np.zeros(13)  # the external terms, the constant row of M
        h = self.h
        self._butcher = np.array([[h / 2, h / 6], [h / 2, h / 3], [h, h / 3], [0.0, h / 6]])[
            :, :, None
        ]
        # the four stages' [c1 M, c2 M], their constant rows one view (written per step)
        Ms = np.empty((4, _NA * _NB, 2, 13))
        Ms[:] = self._butcher[:, None] * self._M[None, :, None, :]
        self._Ms_const = Ms[:, _NB * 7 + _ONE]
        self._Ms = [Ms[i].reshape(_NA * _NB, 26) for i in range(4)]
        assert all(np.shares_memory(Ms, v) for v in self._Ms)
        self._JA, self._A0, self._RQ = self._jacobian_map()
        self._JA1 = np.vstack([self._JA, self._A0])  # the constant feature's row: A0
        self._Gs = self.G * self.w2max  # normalized inputs
        self._Bw = self._Gs[1:4] * self._inv_I[:, None]
        self._Bc0 = np.zeros((12, 4))
        self._Bc0[9:12] = self._Bw
        self._diag = np.arange(12)
        self._buf: tuple[np.ndarray, ...] | None = None

    def thrust(self, w2: np.ndarray, gain: float) -> np.ndarray:
        """Collective thrust (n,) of the inputs (n, 4), with the thrust gain."""
        return gain * (w2 @ self.G[0])

    def _feature_map(self) -> np.ndarray:
        """M (8 x 20, 13): the derivative as ``outer(a, b) @ M`` of the stage buffer's
        views ``a = [q, w, 1]`` and ``b = [v, q, w, 1, h_r, W^2, T q]`` (``_stage``): every
        term of eqs. (1), (2), (7), (8) is a product of one of each (the constant row
        carrying the external terms is written per step): one outer product and one
        matmul per evaluation instead of some fifty 20-element operations."""
        m, iI = self.m, self._inv_I
        M = np.zeros((_NA, _NB, 13))
        one_a = 7
        for i in range(3):
            M[one_a, _V + i, i] = 1.0  # dp = v
            M[one_a, _V + i, 3 + i] = -self.kt[i] / m  # linear drag
            M[4 + i, _ONE, 10 + i] = -self.kr[i] * iI[i]  # rotational drag
        # -T/m R(q) e3, R e3 quadratic in q (unit q: b3_z = w^2 - x^2 - y^2 + z^2)
        for j, k, i, c in (
            (1, 3, 0, 1), (3, 1, 0, 1), (0, 2, 0, 1), (2, 0, 0, 1),
            (2, 3, 1, 1), (3, 2, 1, 1), (0, 1, 1, -1), (1, 0, 1, -1),
            (0, 0, 2, 1), (1, 1, 2, -1), (2, 2, 2, -1), (3, 3, 2, 1),
        ):  # fmt: skip
            M[j, _TQ + k, 3 + i] = -c / m
        # dq = 1/2 q (x) (0, w): q_j w_k
        for j, k, i, c in (
            (1, 0, 0, -1), (2, 1, 0, -1), (3, 2, 0, -1),
            (0, 0, 1, 1), (2, 2, 1, 1), (3, 1, 1, -1),
            (0, 1, 2, 1), (3, 0, 2, 1), (1, 2, 2, -1),
            (0, 2, 3, 1), (1, 1, 3, 1), (2, 0, 3, -1),
        ):  # fmt: skip
            M[j, _W + k, 6 + i] = 0.5 * c
        # -w x I w (eq. 8): w_j w_k
        k = self._gyro_k
        M[4 + 1, _W + 2, 10] = k[0] * iI[0]  # q r
        M[4 + 0, _W + 2, 11] = k[1] * iI[1]  # p r
        M[4 + 0, _W + 1, 12] = k[2] * iI[2]  # p q
        # -w x (0, 0, h_r): (-q h_r, p h_r, 0)
        M[4 + 1, _HR, 10] = -iI[0]
        M[4 + 0, _HR, 11] = iI[1]
        M[one_a, _U : _U + 4, 10:13] = self._G_I  # the motors' torques
        return M.reshape(_NA * _NB, 13)

    def _stage(self, n: int) -> tuple[np.ndarray, ...]:
        """The per-row-count buffers (the horizon's nodes are the same count every step: no
        allocation): the stage state ``xs`` (n, 23) = ``[p, v, q, w, 1, h_r, W^2, T q]``, the
        outer product (n, 8, 20), the stage output (n, 26) and the accumulator (n, 13)."""
        if self._buf is None or len(self._buf[0]) != n:
            xs = np.zeros((n, 13 + _NB - 10))
            xs[:, 13] = 1.0
            F = np.empty((n, _NA, _NB))
            self._buf = (xs, F, np.empty((n, 26)), np.empty((n, 13)))
        return self._buf

    def step(
        self,
        x: np.ndarray,
        u: np.ndarray,
        f_ext: np.ndarray,
        tau_ext: np.ndarray,
        gain: float = 1.0,
    ) -> np.ndarray:
        """States (n, 13) after one period under W^2 inputs (n, 4): classic RK4, each stage
        one ``outer(a, b) @ [c1 M, c2 M]`` giving the next stage's increment and the stage's
        share of the final sum at once (Butcher weights h/2 h/6, h/2 h/3, h h/3, h/6)."""
        xs, F, K, acc = self._stage(len(x))
        a, b = xs[:, 6:14], xs[:, 3 : 3 + _NB]
        Fm = F.reshape(len(x), _NA * _NB)
        uu = xs[:, 15:19]
        np.maximum(u, 0.0, out=uu)
        T = np.matmul(uu, self._G0 * gain)[:, None]
        np.matmul(np.sqrt(uu), self._Jr_spins, out=xs[:, 14])
        c = self._c
        np.multiply(f_ext, 1.0 / self.m, out=c[3:6])
        c[5] += self.g
        np.multiply(tau_ext, self._inv_I, out=c[10:13])
        np.multiply(self._butcher, c, out=self._Ms_const)
        Ms = self._Ms
        tq = xs[:, 19:23]
        q = xs[:, 6:10]
        for _ in range(self.substeps):
            xs[:, :13] = x
            for s in range(4):
                np.multiply(q, T, out=tq)
                np.multiply(a[:, :, None], b[:, None, :], out=F)
                if s == 3:
                    acc += np.matmul(Fm, Ms[3][:, 13:], out=K[:, 13:])
                    break
                np.matmul(Fm, Ms[s], out=K)
                if s == 0:
                    np.add(x, K[:, 13:], out=acc)
                else:
                    acc += K[:, 13:]
                np.add(x, K[:, :13], out=xs[:, :13])
            x = acc.copy()
            qn = x[:, 6:10]
            qn /= np.sqrt(np.einsum("ij,ij->i", qn, qn))[:, None]
        return x

    def _jacobian_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``A = [T q q^T, w] @ JA + A0`` (flattened 12 x 12) and ``R(q) = q q^T @ RQ``: the
        Jacobian's entries are linear in those features (unit q)."""
        RQ = dcm_table()
        m, iI = self.m, self._inv_I
        ix, iy, iz = self.I
        JA = np.zeros((19, 144))
        for r in range(3):
            JA[:16, (3 + r) * 12 + 6] = RQ[:, r * 3 + 1] / m  # T/m R [e3]x: R e2, -R e1
            JA[:16, (3 + r) * 12 + 7] = -RQ[:, r * 3 + 0] / m
        wx, wy, wz = 16, 17, 18
        for row, col, feat, c in (
            (6, 7, wz, 1.0), (6, 8, wy, -1.0), (7, 6, wz, -1.0),  # -[w]x
            (7, 8, wx, 1.0), (8, 6, wy, 1.0), (8, 7, wx, -1.0),
            (9, 10, wz, (iy - iz) * iI[0]), (9, 11, wy, (iy - iz) * iI[0]),  # d(-w x I w)/dw
            (10, 9, wz, (iz - ix) * iI[1]), (10, 11, wx, (iz - ix) * iI[1]),
            (11, 9, wy, (ix - iy) * iI[2]), (11, 10, wx, (ix - iy) * iI[2]),
        ):  # fmt: skip
            JA[feat, row * 12 + col] = c
        A0 = np.zeros((12, 12))
        i3 = np.arange(3)
        A0[i3, 3 + i3] = 1.0
        A0[3 + i3, 3 + i3] = -self.kt / m
        A0[6 + i3, 9 + i3] = 1.0
        A0[9 + i3, 9 + i3] = -self.kr * iI
        return JA, A0.ravel(), RQ

    def continuous_A(self, x: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The continuous error-state A (n, 12, 12) at states x (n, 13) under thrusts T (n,)
        (N), and the features q q^T (n, 16) it was made from."""
        n = len(x)
        q = x[:, 6:10]
        F = np.empty((n, 20))
        qq = (q[:, :, None] * q[:, None, :]).reshape(n, 16)
        np.multiply(qq, T[:, None], out=F[:, :16])
        F[:, 16:19] = x[:, 10:13]
        F[:, 19] = 1.0
        return np.matmul(F, self._JA1).reshape(n, 12, 12), qq

    def jacobians(self, x: np.ndarray, u: np.ndarray, gain: float, dt: float):
        """The error-state Jacobians of one period at the nodes (x (n, 13), W^2 u (n, 4)):
        ``Ad`` (n, 12, 12), ``Bd`` (n, 12, 4) for inputs normalized by W_max^2, from the
        continuous ``A``, ``B`` by the second-order series (as ``tracking``'s linearization,
        whose equations these are, written as feature maps for the horizon's few nodes):
        ``Ad = I + A (dt I + A dt^2 / 2)``, ``Bd = (dt I + A dt^2 / 2) Bc``."""
        n = len(x)
        A, qq = self.continuous_A(x, u @ (gain * self._G0))
        Bc = np.empty((n, 12, 4))
        Bc[:] = self._Bc0  # the rows that do not depend on the node
        b3 = np.matmul(qq, self._RQ[:, 2::3])  # R e3
        np.multiply(b3[:, :, None], (-gain / self.m) * self._Gs[0], out=Bc[:, 3:6, :])
        Mh = A * (0.5 * dt * dt)
        Mh.reshape(n, 144)[:, ::13] += dt
        Ad = np.matmul(A, Mh)
        Ad.reshape(n, 144)[:, ::13] += 1.0
        return Ad, np.matmul(Mh, Bc)


def dcm_table() -> np.ndarray:
    """RQ (16, 9): R(q) flattened as ``(q_j q_k)_jk @ RQ`` for a unit q (the homogeneous
    form: R_00 = w^2 + x^2 - y^2 - z^2, ...), by polarization of ``dcm_many``'s entries."""

    def hom(q):
        w, x, y, z = q
        n2 = w * w + x * x + y * y + z * z
        return (dcm_many(np.array([q])) - np.eye(3)).ravel()[None, :] + n2 * np.eye(3).ravel()

    e = np.eye(4)
    RQ = np.zeros((4, 4, 9))
    for j in range(4):
        RQ[j, j] = hom(e[j])[0]
    for j in range(4):
        for k in range(j + 1, 4):
            both = hom(e[j] + e[k])[0] - RQ[j, j] - RQ[k, k]
            RQ[j, k] = RQ[k, j] = 0.5 * both
    return RQ.reshape(16, 9)
