# Baseline: the tracking MPC linearized once at hover with Euler angles (see EulerMPC).
name: euler
type: euler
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
