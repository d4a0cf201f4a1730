# The paper's MPC (Sec. 3-4): hover model at 1 m, Ts 0.25 s, N = 20, control horizon 2.
# The paper does not publish its weights (MATLAB MPC toolbox); these are ours, chosen so
# that the step responses land near Table 2 (see README "Reproducing the paper").
name: paper
type: paper
sample_time_s: 0.25
prediction_horizon: 20
control_horizon: 2
preview: true                  # use the reference over the horizon (MATLAB: "look ahead")
weights:                       # W_y and W_u of eq. (21), diagonal
  position: [1.0, 1.0, 1.0]
  velocity: [0.3, 0.3, 0.3]
  attitude: [0.0, 0.0, 1.0]       # yaw held (eta_z); roll/pitch free as in a position MPC
  rates: [0.0, 0.0, 0.0]
  input: [0.1, 0.3, 0.3, 1.0]  # u1 (N), u2, u3 (N), u4 (N m), deviation from trim
osqp:
  eps_abs: 1.0e-6
  eps_rel: 1.0e-6
  max_iter: 4000
  polish: false
