"""Controller configs (configs/controllers/*.yaml) loaded into frozen dataclasses.

The controllers take these records and never read YAML themselves. Every error names the
file and the key path (``tracking.yaml: weights.input: must be > 0``), as
``simbridge.model.config.Reader`` reports it. Field names are the YAML keys; the defaults
here are the defaults of a key left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib.util import find_spec

from simbridge.model.config import Reader, open_config

from .faults import Injection

TYPES = ("paper", "tracking", "euler", "px4pos", "geometric", "nmpc")

Vec3 = tuple[float, float, float]


def _nonneg(v: float) -> bool:
    return v >= 0


def _pos(v: float) -> bool:
    return v > 0


# -------------------------------------------------------------------------------- paper
@dataclass(frozen=True)
class PaperWeights:
    """W_y (per output) and W_u (per input) of the paper's cost (21), diagonal."""

    position: Vec3
    velocity: Vec3
    attitude: Vec3
    rates: Vec3
    input: tuple[float, float, float, float]  # u1 (N), u2, u3 (N), u4 (N m)


@dataclass(frozen=True)
class OsqpSettings:
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 4000
    polish: bool = False


@dataclass(frozen=True)
class PaperConfig:
    name: str
    weights: PaperWeights
    sample_time_s: float = 0.25
    prediction_horizon: int = 20
    control_horizon: int = 2
    preview: bool = False  # MATLAB's MPC "look ahead": the future reference over the horizon
    osqp: OsqpSettings = field(default_factory=OsqpSettings)
    source: str = ""


def parse_paper(r: Reader) -> PaperConfig:
    name = r.string("name", "paper")
    Ts = r.number("sample_time_s", 0.25, gt=0.0)
    N = r.integer("prediction_horizon", 20, ge=1)
    Nc = r.integer("control_horizon", 2, ge=1)
    if Nc > N:
        raise r.fail("control_horizon", "must be <= prediction_horizon")
    preview = bool(r.raw("preview", False))
    w = r.sub("weights")
    weights = PaperWeights(
        position=w.vector("position", 3, check=_nonneg, what="must be >= 0"),
        velocity=w.vector("velocity", 3, check=_nonneg, what="must be >= 0"),
        attitude=w.vector("attitude", 3, check=_nonneg, what="must be >= 0"),
        rates=w.vector("rates", 3, check=_nonneg, what="must be >= 0"),
        input=w.vector("input", 4, check=_pos, what="must be > 0"),
    )
    o = r.sub("osqp", {})
    osqp = OsqpSettings(
        eps_abs=o.number("eps_abs", 1e-6, gt=0.0),
        eps_rel=o.number("eps_rel", 1e-6, gt=0.0),
        max_iter=o.integer("max_iter", 4000, ge=1),
        polish=bool(o.raw("polish", False)),
    )
    return PaperConfig(name, weights, Ts, N, Nc, preview, osqp, r.source)


# ----------------------------------------------------------------------------- tracking
@dataclass(frozen=True)
class TrackingWeights:
    position: Vec3
    velocity: Vec3
    attitude: Vec3
    rates: Vec3
    input: float  # on dW^2 / W_max^2 per motor (motors) or the normalized inputs (rates)
    terminal_factor: float = 10.0


@dataclass(frozen=True)
class ObserverConfig:
    enabled: bool = True
    time_constant_s: float = 0.1  # force (wind) estimate
    torque_time_constant_s: float = 0.1  # default: time_constant_s
    thrust_gain_time_constant_s: float = 0.0  # 0 = no thrust-gain estimate
    thrust_gain_excitation: float = 0.2  # x weight: the thrust-vector change that gates it
    # offset-free target (tracking/target.py): "none" (estimates only in the affine term),
    # "thrust" (force along the thrust axis and torque into the feedforward), "full" (and
    # the force across it into an attitude target)
    steady_target: str = "none"


@dataclass(frozen=True)
class AdaptationConfig:
    """Online estimates of the model's parameters (``tracking/adapt.py``); off = the model
    as built from the vehicle file, only the observer's force, thrust gain and torque."""

    enabled: bool = False
    drag_time_constant_s: float = 0.3  # body-axis and rotor drag random walk (at excitation)
    drag_excitation_m_s: float = 0.5  # velocity change vs its 1 s average that opens the gate
    # what that change is measured on: "velocity" (one gate for all four drag states) or
    # "columns" (each state's own regressor, e.g. body-z velocity for dk_z)
    drag_gate: str = "velocity"
    # a drag estimate enters the prediction along the horizon only once it is this large
    # (N s/m; fully at twice it); below, its force now is held over the horizon as the
    # observer's force is: a small estimate is as likely a lag or thrust error as a drag
    drag_use_min_N_s_m: float = 0.0
    drag_max_N_s_m: float = 1.0  # bound on each drag estimate (|correction|)
    # where the drag is learnt: "filter" (states of the observer's force Kalman filter) or
    # "stage" (a second, slow stage regressing the observer's force on the drag regressors,
    # the force filter left exactly as without adaptation: adapt.DragStage)
    drag_stage: str = "filter"
    drag_stage_highpass_s: float = 2.0  # "stage": the slow part of force and regressors removed
    drag_stage_symmetric: bool = False  # "stage": one body drag for x and y
    drag_stage_start_s: float = 0.0  # "stage": learns only after this much of observing
    # "stage": > 0: the thrust force as a nuisance column (at this x weight of regressor), so
    # that a thrust-gain (mass) error's force is no drag; 0: none
    drag_stage_thrust_column: float = 0.0
    motor_lag_time_constant_s: float = 1.0  # motor-lag random walk (at excitation)
    motor_lag_excitation: float = 0.05  # x hover W^2 per period: command change that gates it
    motor_lag_max_s: float = 0.1
    # what the prediction does with the lag estimate (motors): "none" (observer and latency
    # predictor only), "feedforward" (lead ff + tau dff/dt), "qp" (and the lag map in the QP)
    lag_compensation: str = "none"


@dataclass(frozen=True)
class RatesInterfaceConfig:
    """The ``rates`` interface: bounds and input scaling. The vehicle's rate loop is modelled
    from its PX4 parameters read over MAVLink (``tracking.ratemodel``), not configured here."""

    rate_limit_rad_s: float = 6.0
    rate_input_scale_rad_s: float = 6.0  # normalizes the rate inputs in the cost
    thrust_min: float = 0.02
    thrust_input_weight_factor: float = 4.0
    # how much of PX4's rate loop the model has beyond its P/D/FF samples (ratemodel.py):
    # "plain" (the samples only; the integrator and the allocator left to the observer) or
    # "px4" (also PX4's integrator, replicated on the client, its torque in the rate
    # feedforward, and the rotors' gyroscopic torque in the feedforward and the interval model)
    loop_model: str = "plain"
    # the vehicle allocator's motor range (roll and pitch at the loop's first sample) as QP
    # rows on every stage (condensed QP, OSQP): the model then holds at the loop's top, but
    # at N = 20 the loop gains little, the step mission loses 5 % and the step costs 1.8x
    # (docs/controllers.md, 2026-12-25), so off by default
    allocator_rows: bool = False
    # the torque side's scale the vehicle shows (``ratemodel.AuthorityEstimate``: authority and
    # rotor drag per axis, from each period's rate prediction error, gated on its
    # sensitivity's change): the time constant of its random walk (0 = off: the model's
    # authority), the sensitivity (rad/s per unit of ln scale) at which it runs at full rate,
    # and the relative change of the estimate that rebuilds the rate model (and the reference)
    authority_time_constant_s: float = 0.0
    authority_excitation_rad_s: float = 0.005
    authority_rebuild: float = 0.02
    # the estimate in the MPC's rates model (its feedforward, QP, replica, observer and
    # latency predictor), rebuilt past authority_rebuild; False: estimated and reported only
    authority_use: bool = False

    @property
    def model_integrator(self) -> bool:
        return self.loop_model == "px4"


LOOP_MODELS = ("plain", "px4")


@dataclass(frozen=True)
class TrackingConfig:
    """``type: tracking`` or ``type: euler`` (the same settings; see EulerMPC)."""

    name: str
    weights: TrackingWeights
    type: str = "tracking"
    period_s: float = 0.01
    horizon: int = 20
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    state_delay_s: float = 0.0
    qp_form: str = "condensed"  # or "sparse": the same QP, states kept as variables
    rates_interface: RatesInterfaceConfig = field(default_factory=RatesInterfaceConfig)
    inject_failure: Injection = field(default_factory=Injection)  # off unless configured
    source: str = ""
    adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)
    solver: str = "osqp"  # the condensed QP's backend (QP_SOLVERS; tracking/solvers.py)
    # the reference's own one-period residual under the model, in the feedforward and the
    # QP's affine term
    # (tracking/refresidual.py; type tracking only): "none", "motors" (in that interface
    # only) or "all" (both interfaces)
    reference_residual: str = "none"


# the condensed QP's backends (``tracking/solvers.py``) -> the Python module each needs (all
# but OSQP from the ``solvers`` extra)
QP_SOLVERS = {
    "osqp": "osqp",
    "daqp": "daqp",
    "proxqp": "proxsuite",
    "piqp": "piqp",
    "qpalm": "qpalm",
    "clarabel": "clarabel",
}


def _qp_solver(r: Reader, qp_form: str) -> str:
    solver = r.string("solver", "osqp", choices=tuple(QP_SOLVERS))
    if solver != "osqp" and qp_form != "condensed":
        raise r.fail("solver", f"{solver} needs qp_form: condensed (the sparse form is OSQP's)")
    if find_spec(QP_SOLVERS[solver]) is None:
        raise r.fail(
            "solver", f"{solver}: package {QP_SOLVERS[solver]!r} not installed (the solvers extra)"
        )
    return solver


def _reference_residual(r: Reader, kind: str) -> str:
    which = r.string("reference_residual", "none", choices=RESIDUAL_CHOICES)
    if which != "none" and kind != "tracking":
        raise r.fail("reference_residual", f"needs type: tracking (quaternion error), not {kind}")
    return which


RESIDUAL_CHOICES = ("none", "motors", "all")


# keys of the rate-loop model configs had before the model came from the vehicle's parameters
REMOVED_RATE_KEYS = ("rate_p_per_s", "rate_ff_per_s", "rate_loop_time_constant_s")


def _rates_interface(rl: Reader) -> RatesInterfaceConfig:
    for key in REMOVED_RATE_KEYS:
        if rl.has(key):
            raise rl.fail(
                key,
                "no longer configurable: the rate-loop model is built from the vehicle's "
                "MC_*RATE_* parameters read over MAVLink",
            )
    return RatesInterfaceConfig(
        rate_limit_rad_s=rl.number("rate_limit_rad_s", 6.0, gt=0.0),
        rate_input_scale_rad_s=rl.number("rate_input_scale_rad_s", 6.0, gt=0.0),
        thrust_min=rl.number("thrust_min", 0.02, ge=0.0, le=1.0),
        thrust_input_weight_factor=rl.number("thrust_input_weight_factor", 4.0, gt=0.0),
        loop_model=rl.string("loop_model", "plain", choices=LOOP_MODELS),
        allocator_rows=_flag(rl, "allocator_rows", False),
        authority_time_constant_s=rl.number("authority_time_constant_s", 0.0, ge=0.0),
        authority_excitation_rad_s=rl.number("authority_excitation_rad_s", 0.005, gt=0.0),
        authority_rebuild=rl.number("authority_rebuild", 0.02, gt=0.0),
        authority_use=_flag(rl, "authority_use", False),
    )


def _flag(r: Reader, key: str, default: bool) -> bool:
    v = r.raw(key, default)
    if not isinstance(v, bool):
        raise r.fail(key, "must be true or false")
    return v


def parse_tracking(r: Reader) -> TrackingConfig:
    kind = r.string("type", "tracking", choices=("tracking", "euler"))
    name = r.string("name", "tracking")
    period = r.number("period_s", 0.01, gt=0.0)
    horizon = r.integer("horizon", 20, ge=2)
    w = r.sub("weights")
    weights = TrackingWeights(
        position=w.vector("position", 3, check=_nonneg),
        velocity=w.vector("velocity", 3, check=_nonneg),
        attitude=w.vector("attitude", 3, check=_nonneg),
        rates=w.vector("rates", 3, check=_nonneg),
        input=w.number("input", gt=0.0),
        terminal_factor=w.number("terminal_factor", 10.0, ge=1.0),
    )
    dob = r.sub("observer", {})
    tau = dob.number("time_constant_s", 0.1, gt=0.0)
    observer = ObserverConfig(
        enabled=bool(dob.raw("enabled", True)),
        time_constant_s=tau,
        torque_time_constant_s=dob.number("torque_time_constant_s", tau, gt=0.0),
        thrust_gain_time_constant_s=dob.number("thrust_gain_time_constant_s", 0.0, ge=0.0),
        thrust_gain_excitation=dob.number("thrust_gain_excitation", 0.2, ge=0.0),
        steady_target=dob.string("steady_target", "none", choices=("none", "thrust", "full")),
    )
    delay = r.number("state_delay_s", 0.0, ge=0.0)
    qp_form = r.string("qp_form", "condensed", choices=("condensed", "sparse"))
    rates = _rates_interface(r.sub("rates_interface", {}))
    inj = r.sub("inject_failure", {})
    injection = Injection(
        fraction=inj.number("fraction", 0.0, ge=0.0, le=1.0),
        seed=inj.integer("seed", 0, ge=0),
        burst_start_step=inj.integer("burst_start_step", -1),
        burst_steps=inj.integer("burst_steps", 0, ge=0),
    )
    ad = r.sub("adaptation", {})

    if not isinstance(ad.raw("enabled", False), bool):
        raise ad.fail("enabled", "must be true or false")
    adaptation = AdaptationConfig(
        enabled=ad.raw("enabled", False),
        drag_time_constant_s=ad.number("drag_time_constant_s", 0.3, gt=0.0),
        drag_excitation_m_s=ad.number("drag_excitation_m_s", 0.5, gt=0.0),
        drag_gate=ad.string("drag_gate", "velocity", choices=("velocity", "columns")),
        drag_use_min_N_s_m=ad.number("drag_use_min_N_s_m", 0.0, ge=0.0),
        drag_max_N_s_m=ad.number("drag_max_N_s_m", 1.0, ge=0.0),
        drag_stage=ad.string("drag_stage", "filter", choices=("filter", "stage")),
        drag_stage_highpass_s=ad.number("drag_stage_highpass_s", 2.0, gt=0.0),
        drag_stage_symmetric=bool(ad.raw("drag_stage_symmetric", False)),
        drag_stage_start_s=ad.number("drag_stage_start_s", 0.0, ge=0.0),
        drag_stage_thrust_column=ad.number("drag_stage_thrust_column", 0.0, ge=0.0),
        motor_lag_time_constant_s=ad.number("motor_lag_time_constant_s", 1.0, gt=0.0),
        motor_lag_excitation=ad.number("motor_lag_excitation", 0.05, gt=0.0),
        motor_lag_max_s=ad.number("motor_lag_max_s", 0.1, ge=0.0),
        lag_compensation=ad.string(
            "lag_compensation", "none", choices=("none", "feedforward", "qp")
        ),
    )
    return TrackingConfig(
        name,
        weights,
        kind,
        period,
        horizon,
        observer,
        delay,
        qp_form,
        rates,
        injection,
        r.source,
        adaptation,
        solver=_qp_solver(r, qp_form),
        reference_residual=_reference_residual(r, kind),
    )


# ------------------------------------------------------------------------------- px4pos
@dataclass(frozen=True)
class PX4PosConfig:
    """``type: px4pos``: no controller on the client, setpoints to the vehicle's position
    loop (``offboard.controllers.px4pos``). The ``send_*`` keys choose the type_mask: all
    three on is MAVSDK's ``set_position_velocity_acceleration_ned`` (yaw rate ignored);
    acceleration off is ``set_position_velocity_ned``, both off ``set_position_ned``."""

    name: str
    type: str = "px4pos"
    period_s: float = 0.01
    send_velocity: bool = True
    send_acceleration: bool = True
    send_yaw_rate: bool = False
    source: str = ""


def _flag(r: Reader, key: str, default: bool) -> bool:
    v = r.raw(key, default)
    if not isinstance(v, bool):
        raise r.fail(key, f"must be true or false, got {v!r}")
    return v


def parse_px4pos(r: Reader) -> PX4PosConfig:
    return PX4PosConfig(
        name=r.string("name", "px4pos"),
        period_s=r.number("period_s", 0.01, gt=0.0),
        send_velocity=_flag(r, "send_velocity", True),
        send_acceleration=_flag(r, "send_acceleration", True),
        send_yaw_rate=_flag(r, "send_yaw_rate", False),
        source=r.source,
    )


# ---------------------------------------------------------------------------- geometric
@dataclass(frozen=True)
class LoopTarget:
    """A second-order error dynamics target: natural frequency (rad/s) and damping ratio."""

    natural_frequency_rad_s: float
    damping: float


@dataclass(frozen=True)
class GeometricConfig:
    """``type: geometric`` (``offboard.controllers.geometric``): SE(3) tracking with gains
    from bandwidth targets scaled by the vehicle's mass and inertia (``geometric.gains``)."""

    name: str
    position: LoopTarget
    attitude: LoopTarget  # roll and pitch
    yaw: LoopTarget
    period_s: float = 0.01
    integral_time_constant_s: float = 0.0  # position integral, K_i = K_x / this; 0 = off
    integral_limit_m_s2: float = 4.0  # the integral's force bound, per unit mass
    feedback_accel_limit_m_s2: float = 10.0  # |K_x e_x| <= m x this (the sum: twice)
    attitude_rate_limit_rad_s: float = 6.0  # the rate the attitude error asks for, bounded
    delay_phase_budget_rad: float = 0.6  # attitude bandwidth <= this / the actuation delay
    feedforward_lead_s: float = 0.0  # the feedforward sampled this far after the state
    rate_limit_rad_s: float = 12.0
    thrust_min: float = 0.05  # collective floor / T_max, both interfaces: torque authority
    state_delay_s: float = 0.0
    source: str = ""


GEOMETRIC_KEYS = (
    "name",
    "type",
    "period_s",
    "position",
    "attitude",
    "yaw",
    "integral_time_constant_s",
    "integral_limit_m_s2",
    "feedback_accel_limit_m_s2",
    "attitude_rate_limit_rad_s",
    "thrust_min",
    "delay_phase_budget_rad",
    "feedforward_lead_s",
    "rates_interface",
    "state_delay_s",
)


def _only(r: Reader, keys: tuple[str, ...]) -> None:
    """A misspelt gain would silently fly the default: every key must be known."""
    for k in r.data:
        if k not in keys:
            raise r.fail(str(k), f"unknown key; valid: {', '.join(keys)}")


def _target(r: Reader, key: str) -> LoopTarget:
    t = r.sub(key)
    _only(t, ("natural_frequency_rad_s", "damping"))
    return LoopTarget(
        natural_frequency_rad_s=t.number("natural_frequency_rad_s", gt=0.0),
        damping=t.number("damping", gt=0.0),
    )


def parse_geometric(r: Reader) -> GeometricConfig:
    _only(r, GEOMETRIC_KEYS)
    ri = r.sub("rates_interface", {})
    _only(ri, ("rate_limit_rad_s",))
    return GeometricConfig(
        name=r.string("name", "geometric"),
        position=_target(r, "position"),
        attitude=_target(r, "attitude"),
        yaw=_target(r, "yaw"),
        period_s=r.number("period_s", 0.01, gt=0.0),
        integral_time_constant_s=r.number("integral_time_constant_s", 0.0, ge=0.0),
        integral_limit_m_s2=r.number("integral_limit_m_s2", 4.0, ge=0.0),
        feedback_accel_limit_m_s2=r.number("feedback_accel_limit_m_s2", 10.0, gt=0.0),
        attitude_rate_limit_rad_s=r.number("attitude_rate_limit_rad_s", 6.0, gt=0.0),
        delay_phase_budget_rad=r.number("delay_phase_budget_rad", 0.6, gt=0.0, le=1.5),
        feedforward_lead_s=r.number("feedforward_lead_s", 0.0, ge=0.0),
        rate_limit_rad_s=ri.number("rate_limit_rad_s", 12.0, gt=0.0),
        thrust_min=r.number("thrust_min", 0.05, ge=0.0, le=1.0),
        state_delay_s=r.number("state_delay_s", 0.0, ge=0.0),
        source=r.source,
    )


# --------------------------------------------------------------------------------- nmpc
NMPC_SOLVERS = ("osqp", "acados")  # acados: optional, the issue-15 peer (nmpc/acados.py)


@dataclass(frozen=True)
class NmpcConfig:
    """``type: nmpc`` (``offboard.controllers.nmpc``): the tracking settings (weights, horizon,
    observer, rates interface, latency) in ``tracking``, read from the same top-level keys,
    and the real-time iteration's own under ``nmpc:``."""

    tracking: TrackingConfig
    integrator_steps: int = 1  # RK4 steps per period in the prediction model (motors)
    solver: str = "osqp"
    eps: float = 1e-3  # OSQP eps_abs = eps_rel
    max_iter: int = 200
    # where the QP's Jacobians are taken: at the guess (RTI), or at the reference as in
    # tracking (the gaps and the cost stay the guess's); auto: the control mode's
    # (nmpc/rti.py LINEARIZE_AUTO: guess in motors, reference in rates); docs/controllers.md
    linearize_at: str = "auto"

    @property
    def name(self) -> str:
        return self.tracking.name

    @property
    def type(self) -> str:
        return "nmpc"

    @property
    def period_s(self) -> float:
        return self.tracking.period_s


NMPC_KEYS = ("integrator_steps", "solver", "eps", "max_iter", "linearize_at")


def parse_nmpc(r: Reader) -> NmpcConfig:
    tracking = parse_tracking(Reader({**r.data, "type": "tracking"}, r.source))
    if tracking.adaptation.enabled:
        raise r.fail("adaptation.enabled", "not supported by type nmpc (set it false)")
    if r.has("qp_form") and tracking.qp_form != "condensed":
        raise r.fail("qp_form", "type nmpc solves the condensed QP only")
    if r.has("inject_failure"):
        raise r.fail("inject_failure", "not supported by type nmpc")
    n = r.sub("nmpc", {})
    for k in n.data:
        if k not in NMPC_KEYS:
            raise n.fail(str(k), f"unknown key; valid: {', '.join(NMPC_KEYS)}")
    return NmpcConfig(
        tracking=replace(tracking, name=r.string("name", "nmpc"), type="nmpc"),
        integrator_steps=n.integer("integrator_steps", 1, ge=1),
        solver=n.string("solver", "osqp", choices=NMPC_SOLVERS),
        eps=n.number("eps", 1e-3, gt=0.0),
        max_iter=n.integer("max_iter", 200, ge=1),
        linearize_at=n.string("linearize_at", "auto", choices=("auto", "guess", "reference")),
    )


ControllerConfig = PaperConfig | TrackingConfig | PX4PosConfig | GeometricConfig | NmpcConfig


def parse_controller(r: Reader) -> ControllerConfig:
    """The record for a config's ``type`` (paper, tracking, euler, px4pos or geometric)."""
    kind = r.string("type", choices=TYPES)
    if kind == "px4pos":
        return parse_px4pos(r)
    if kind == "geometric":
        return parse_geometric(r)
    if kind == "nmpc":
        return parse_nmpc(r)
    return parse_paper(r) if kind == "paper" else parse_tracking(r)


def load_controller_config(name_or_path: str) -> ControllerConfig:
    """configs/controllers/<name>.yaml, or a path to a YAML file."""
    return parse_controller(open_config("controllers", name_or_path))
