"""The peer of issue 15: an acados SQP-RTI NMPC (HPIPM) on the same model and weights,
``nmpc.solver: acados`` (``configs/controllers/nmpc_acados.yaml``; ``motors`` only).

Optional: it needs the acados Python interface with its compiled libraries and the template
renderer (the ``comma-deps-acados`` wheel ships all three, so no download at run time) and a C
compiler (acados generates and compiles the solver's C code on first use; the build is kept in
``$TMPDIR/quatmpc-acados-<hash>`` and reused). That wheel's layout is not the one
``acados_template`` looks for (``$ACADOS_SOURCE_DIR/{lib,include,bin}`` and
``interfaces/acados_template/acados_template``): ``_acados_root`` builds that tree of symlinks
beside the build, and its libraries are loaded ``RTLD_GLOBAL`` before the solver's (else
``libqpOASES_e.so.3.1`` is not found without ``LD_LIBRARY_PATH``).

The problem is the issue's: the rigid body of eqs. (1), (2), (7), (8) (rotor gyroscopic term
included), inputs W^2 / W_max^2 bounded to the motor limits, explicit RK4 stages of one
period, N stages, the tracking weights on (p, v, q, w) and on the inputs' deviation from the
flatness feedforward (linear least squares; the quaternion's weight 4x the attitude weight, as
|q - q_ref|^2 = |d_theta|^2 / 4 for small errors), 10x at the end. No disturbance observer,
no latency prediction: the peer as it was flown.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from offboard.controllers.base import Command, Control
from offboard.controllers.config import NmpcConfig
from offboard.flatness import flat_reference
from offboard.missions import Reference
from simbridge.model.config import ConfigError
from simbridge.model.vehicle import VehicleParams

CHUNK = 400


def _acados_root(build: Path) -> Path:
    """An ``ACADOS_SOURCE_DIR`` of symlinks into the installed wheel; its libraries loaded."""
    import acados

    root = build / "acados_root"
    links = {
        root / "lib": Path(acados.LIB_DIR),
        root / "include": Path(acados.INCLUDE_DIR),
        root / "bin": Path(acados.BIN_DIR),
        root / "interfaces" / "acados_template" / "acados_template": Path(acados.TEMPLATE_DIR),
    }
    for link, target in links.items():
        link.parent.mkdir(parents=True, exist_ok=True)
        if not link.exists():
            link.symlink_to(target, target_is_directory=True)
    for lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        ctypes.CDLL(str(Path(acados.LIB_DIR) / lib), mode=ctypes.RTLD_GLOBAL)
    return root


def _model(p: VehicleParams):
    from acados.acados_template import AcadosModel
    from casadi import SX, sqrt, vertcat

    x = SX.sym("x", 13)
    u = SX.sym("u", 4)  # W^2 / W_max^2
    w2 = u * p.omega_max_rad_s**2
    G = np.asarray(p.mixer)
    T = sum(G[0, i] * w2[i] for i in range(4))
    tau = [sum(G[r, i] * w2[i] for i in range(4)) for r in (1, 2, 3)]
    hr = p.rotor_inertia_kg_m2 * sum(p.spins[i] * sqrt(w2[i] + 1e-9) for i in range(4))
    vx, vy, vz, qw, qx, qy, qz, wp, wq, wr = (x[i] for i in range(3, 13))
    m, g = p.mass_kg, p.gravity_m_s2
    Ix, Iy, Iz = p.inertia_kg_m2
    kt, kr = p.drag_translational_N_s_m, p.drag_rotational_N_m_s
    f = vertcat(
        vx,
        vy,
        vz,
        (-T * 2 * (qx * qz + qw * qy) - kt[0] * vx) / m,
        (-T * 2 * (qy * qz - qw * qx) - kt[1] * vy) / m,
        g + (-T * (1 - 2 * (qx * qx + qy * qy)) - kt[2] * vz) / m,
        -0.5 * (qx * wp + qy * wq + qz * wr),
        0.5 * (qw * wp + qy * wr - qz * wq),
        0.5 * (qw * wq + qz * wp - qx * wr),
        0.5 * (qw * wr + qx * wq - qy * wp),
        ((Iy - Iz) * wq * wr - wq * hr + tau[0] - kr[0] * wp) / Ix,
        ((Iz - Ix) * wp * wr + wp * hr + tau[1] - kr[1] * wq) / Iy,
        ((Ix - Iy) * wp * wq + tau[2] - kr[2] * wr) / Iz,
    )
    model = AcadosModel()
    model.name = "quatmpc_peer"
    model.x, model.u = x, u
    model.xdot = SX.sym("xdot", 13)
    model.f_expl_expr = f
    model.f_impl_expr = model.xdot - f
    return model


class AcadosNMPC:
    """The peer; the controller contract of ``base.py`` (motors only)."""

    kind = "nmpc"

    def __init__(self, vehicle: VehicleParams, cfg: NmpcConfig, control: Control | str):
        self.control = Control.parse(control)
        if self.control != Control.MOTORS:
            raise ConfigError("--control", "", "rates: the acados peer flies motors only")
        try:
            import acados  # noqa: F401
        except ImportError:
            raise ConfigError(
                cfg.tracking.source,
                "nmpc.solver",
                "acados is not installed (pip install -e '.[peer]', the comma-deps-acados wheel;"
                " docs/controllers.md)",
            ) from None
        tc = cfg.tracking
        self.cfg, self.vehicle = cfg, vehicle
        self.name, self.period_s, self.N = tc.name, tc.period_s, tc.horizon
        self.w2max = vehicle.omega_max_rad_s**2
        self.u_lo = vehicle.omega_min_rad_s**2 / self.w2max
        self.G_inv = np.linalg.inv(np.asarray(vehicle.mixer))
        self._solver = self._build()
        self.reset()

    def _build(self):
        from acados.acados_template import AcadosOcp, AcadosOcpSolver

        tc, p = self.cfg.tracking, self.vehicle
        w = tc.weights
        key = repr((tc.weights, tc.period_s, tc.horizon, p)).encode()
        build = Path(tempfile.gettempdir()) / f"quatmpc-acados-{hashlib.sha1(key).hexdigest()[:12]}"
        build.mkdir(parents=True, exist_ok=True)
        os.environ["ACADOS_SOURCE_DIR"] = str(_acados_root(build))
        ocp = AcadosOcp()
        ocp.model = _model(p)
        ocp.dims.N = self.N
        ny = 13 + 4
        att = 4.0 * np.array(w.attitude)  # on (q_x, q_y, q_z); the scalar part as q_x
        qd = np.array([*w.position, *w.velocity, att[0], *att, *w.rates])
        ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
        ocp.cost.W = np.diag([*qd, *([w.input] * 4)])
        ocp.cost.W_e = np.diag(qd * w.terminal_factor)
        ocp.cost.Vx = np.vstack([np.eye(13), np.zeros((4, 13))])
        ocp.cost.Vu = np.vstack([np.zeros((13, 4)), np.eye(4)])
        ocp.cost.Vx_e = np.eye(13)
        ocp.cost.yref, ocp.cost.yref_e = np.zeros(ny), np.zeros(13)
        ocp.constraints.lbu = np.full(4, self.u_lo)
        ocp.constraints.ubu = np.ones(4)
        ocp.constraints.idxbu = np.arange(4)
        ocp.constraints.x0 = np.array([0, 0, -1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0])
        so = ocp.solver_options
        so.tf = self.N * self.period_s
        so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        so.hessian_approx = "GAUSS_NEWTON"
        so.integrator_type = "ERK"
        so.sim_method_num_stages = 4
        so.sim_method_num_steps = 1
        so.nlp_solver_type = "SQP_RTI"
        ocp.code_export_directory = str(build / "c_generated_code")
        json = str(build / "ocp.json")
        lib = build / "c_generated_code" / "libacados_ocp_solver_quatmpc_peer.so"
        fresh = not lib.exists()
        return AcadosOcpSolver(ocp, json_file=json, build=fresh, generate=fresh, verbose=False)

    # -- the contract ------------------------------------------------------------------
    def reset(self) -> None:
        self._chunk = None
        self.fallbacks = 0

    def prepare(self, ref: Reference, t0_s: float, t1_s: float) -> None:
        n = int(round((t1_s - t0_s) / self.period_s)) + 1
        self._make_chunk(ref, int(round(t0_s / self.period_s)), max(n, 1))

    def set_state_delay(self, delay_s: float) -> None:
        """The peer predicts nothing forward (as it was flown)."""

    def set_max_thrust(self, T_max_N: float) -> None:
        """Motors only: the thrust at full command does not enter."""

    def set_rate_params(self, params: Mapping[str, float]) -> None:
        """Motors only: no rate loop to model."""

    def describe(self) -> dict:
        return {
            "name": self.name,
            "type": "nmpc",
            "solver": "acados",
            "control": self.control.value,
            "period_s": self.period_s,
            "horizon": self.N,
            "limits": {
                "rate_limit_rad_s": None,
                "thrust_min": self.u_lo,
                "max_thrust_N": self.vehicle.max_thrust_N,
            },
        }

    def estimates(self) -> dict:
        return {}

    def _make_chunk(self, ref: Reference, i0: int, n: int = CHUNK) -> None:
        ts = (i0 + np.arange(n + self.N + 1)) * self.period_s
        fr, _ = flat_reference(ref, ts, self.vehicle)
        ff = np.einsum("ij,nj->ni", self.G_inv, np.column_stack([fr.thrust_N, fr.torque_Nm]))
        y = np.column_stack([fr.pos, fr.vel, fr.q, fr.omega, ff / self.w2max])
        self._chunk = (ref, i0, n, y)

    def update(self, t_s: float, x: np.ndarray, ref: Reference) -> Command:
        t0 = time.perf_counter()
        i = int(round(t_s / self.period_s))
        c = self._chunk
        if c is None or not (c[1] <= i <= c[1] + c[2]) or not (c[0] is ref or c[0] == ref):
            self._make_chunk(ref, i)
            c = self._chunk
        y = c[3][i - c[1] :]
        s = self._solver
        x0 = np.array(x[:13], float)
        if float(x0[6:10] @ y[0, 6:10]) < 0.0:
            x0[6:10] *= -1.0  # the reference's sign: the least squares compares components
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        for k in range(self.N):
            s.set(k, "yref", y[k])
        s.set(self.N, "yref", y[self.N, :13])
        status = s.solve()
        u = np.clip(s.get(0, "u"), self.u_lo, 1.0)
        why = "ok"
        if status not in (0, 2) or not np.all(np.isfinite(u)):
            self.fallbacks += 1
            why = f"acados: status {status}"
            u = np.clip(y[0, 13:17], self.u_lo, 1.0)
        w2 = u * self.w2max
        return Command(
            omega_cmd_rad_s=np.sqrt(w2),
            u=np.asarray(self.vehicle.mixer) @ w2,
            status=why,
            solve_time_s=time.perf_counter() - t0,
        )
