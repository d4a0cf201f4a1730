# Tracking MPC: flatness feedforward + LTV error-state MPC + disturbance observer.
name: tracking
type: tracking
period_s: 0.01          # 100 Hz
horizon: 20             # N = 20 stages (0.2 s at 100 Hz)
# the condensed QP's solver: osqp (default), or daqp, proxqp, piqp, qpalm, clarabel from the
# `solvers` extra (docs/benchmarks.md, "QP solvers": none is 2x faster at p99 than OSQP here)
solver: osqp
# the reference's own one-period residual under the model: what the inputs can reach of
# it in the feedforward, the rest in the QP's affine term
# (tracking/refresidual.py): the flatness torque has no rotor gyroscopic term, and the
# feedforward is held over the period. none, motors (that interface only) or all. motors:
# circle_fast 0.741 -> 0.015 mm; in rates (all) 1.46 -> 1.53 mm, so off there
reference_residual: motors
weights:
  position: [200.0, 200.0, 200.0]
  velocity: [10.0, 10.0, 10.0]
  attitude: [2.0, 2.0, 2.0]
  rates: [0.05, 0.05, 0.05]
  input: 1.0            # on dW^2 / W_max^2 per motor
  terminal_factor: 10.0
observer:
  enabled: true
  time_constant_s: 0.1            # force (wind) estimate
  # The torque estimate is slower: with unmodelled actuator lag and telemetry latency
  # (30 ms + 20 ms) a 0.1 s torque estimate closes a fast loop through the observer and
  # limit-cycles (circle_fast: 45 mm -> 5 mm RMSE with 1.0 s); torque disturbances here are slow.
  torque_time_constant_s: 1.0
  # thrust gain (a mass error) estimated with the force (Kalman filter); 0 = off. Learnt
  # only while the thrust vector changes by >= 0.2 x the weight (1 s average): in hover or
  # a gentle flight it is not observable and would take up vertical gusts
  thrust_gain_time_constant_s: 0.3
  thrust_gain_excitation: 0.2
  # offset-free target (docs/adaptation.md section 2): the estimated force along the thrust
  # axis and the torque into the feedforward, the force across it into an attitude target,
  # so that holding against them costs nothing in the QP (none: only the affine term; the
  # penalized input and attitude left a steady error: helix, mass +20 %: 1.25 -> 0.11 mm)
  steady_target: full
rates_interface:
  # body-rate setpoint bound: the loop's reference needs 8.3 rad/s at the top (thrust
  # direction turns fastest where the thrust is smallest); PX4's acro maximum is 720 deg/s
  rate_limit_rad_s: 12.0
  rate_input_scale_rad_s: 6.0   # normalizes the rate inputs in the cost
  thrust_min: 0.02
  thrust_input_weight_factor: 4.0   # dT/T_max weighs like dW^2/W_max^2 on all 4 motors
  # the rate loop's model beyond its P/D/FF samples: px4 = also PX4's integrator (replicated
  # on the client, its torque in the rate feedforward) and the rotors' gyroscopic torque
  # (docs/controllers.md, 2026-12-25: helix 0.022 -> 0.0013 mm, circle_fast 1.46 -> 0.10 mm);
  # plain = the samples only
  loop_model: px4
  # the allocator's motor range as QP rows: the model holds at the loop's top; the loop 34.0 ->
  # 33.7 mm at this horizon (15.0 at N = 40), step 143 -> 149 mm and the step time 1.8x: off
  allocator_rows: false
  # the torque side's scale the vehicle shows (authority and rotor drag per axis, learnt from
  # the rate prediction error; docs/controllers.md, 2026-12-25 (2)): 0 = off; reported in
  # estimates() when on; authority_use puts it into the model (issue5 circle_fast 9.1 ->
  # 39 mm: the motor lag read as authority), so a diagnostic only
  authority_time_constant_s: 0.0
  authority_excitation_rad_s: 0.005
  authority_use: false
  # the autopilot's rate loop is modelled from its MC_*RATE_* parameters, read over MAVLink
adaptation:
  # online model adaptation (docs/adaptation.md): linear drag per body axis and rotor drag
  # (force Kalman filter, with the thrust gain), motor time constant and torque bias (torque
  # Kalman filter, motors); each random walk runs only while its regressor is excited.
  # On since section 5 (better or equal within 2 % on 118 of 120 rows, worst 1.027x)
  enabled: true
  # a parameter, not a disturbance: 10 s (0.3 s learnt spurious drag from lag and thrust
  # errors: figure8 lag 0.17 -> 0.26 mm, circle_fast motors_uneven 0.57 -> 0.81)
  drag_time_constant_s: 10.0
  drag_excitation_m_s: 0.15     # regressor change vs its 1 s average that opens the gate
  drag_gate: columns            # each drag state on its own regressor's change
  drag_use_min_N_s_m: 0.03      # smaller estimates are held as the force now, not predicted
  drag_max_N_s_m: 1.0
  motor_lag_time_constant_s: 0.3
  motor_lag_excitation: 0.01    # x hover W^2 per period of one motor's command change
  # 0: no lag estimate. With lag_compensation none the estimate only hid the lag from the
  # observer, whose force then no longer made up for it (circle_fast lag 0.35 -> 0.39 mm),
  # and it took up the centre-of-mass torque on the loop (tau 57 ms, 1.59 -> 3.51 mm)
  motor_lag_max_s: 0.0
  # the lag estimate in the prediction (motors): none = observer and latency predictor only;
  # feedforward = lead ff + tau dff/dt; qp = also the lag's map in the condensed QP. Measured
  # (30 ms lag plant, circle_fast, tau known): none 0.55 mm, feedforward 0.73, qp 1.63
  lag_compensation: none
