# Nonlinear MPC by real-time iteration (offboard/controllers/nmpc): the full quaternion model,
# linearized each step along the previous solution shifted one step; the tracking MPC's
# weights, horizon, observer, feedforward and rates interface (the same keys as tracking.yaml).
name: nmpc
type: nmpc
period_s: 0.01          # 100 Hz
horizon: 20             # N = 20 stages (0.2 s at 100 Hz)
weights:
  position: [200.0, 200.0, 200.0]
  velocity: [10.0, 10.0, 10.0]
  attitude: [2.0, 2.0, 2.0]
  rates: [0.05, 0.05, 0.05]
  input: 1.0            # on dW^2 / W_max^2 per motor
  terminal_factor: 10.0
observer:
  enabled: true
  time_constant_s: 0.1
  torque_time_constant_s: 1.0
  thrust_gain_time_constant_s: 0.3
  thrust_gain_excitation: 0.2
  # steady_target is not set (none). NonlinearMPC.update applies it since issue 12's third
  # round (nmpc/steady.py), but `full` fails the shipping rule of docs/adaptation.md section 4
  # on the mismatch plants: 31 of 32 rows within 1.02x (helix com_offset motors 0.0734 ->
  # 0.0527 mm, circle_fast mass_inertia 5.59 -> 5.23) but circle_fast com_offset motors
  # 0.191 -> 0.224 mm (1.17x > 1.10x), from the torque feedforward (docs/plants.md, third round).
rates_interface:
  rate_limit_rad_s: 12.0
  # 12 (tracking: 6): the NMPC's rate inputs weighted half as much; loop 34.9 -> 33.8 mm
  # (tracking@rates 34.2), circle_fast 1.40 -> 1.05 (docs/controllers.md, the NMPC, "Rates")
  rate_input_scale_rad_s: 12.0
  thrust_min: 0.02
  thrust_input_weight_factor: 4.0
nmpc:
  integrator_steps: 1   # RK4 steps of the prediction model per period (motors)
  solver: osqp          # the condensed QP; acados is not installable here (docs/controllers.md)
  eps: 0.001            # OSQP eps_abs = eps_rel
  max_iter: 200
  # the QP's Jacobians at the guess (RTI) or at the reference (as tracking; gaps and cost
  # stay the guess's); auto: guess in motors, reference in rates (at the guess the rates
  # loop is lost: 399 mm, at the reference 34.9; docs/controllers.md)
  linearize_at: auto
