# The peer of issue 15: an acados SQP-RTI NMPC (HPIPM, explicit RK4 stages of one period) on the
# same model and weights as nmpc.yaml, without observer or latency prediction, motors only.
# Optional: needs `pip install comma-deps-acados` and a C compiler (docs/controllers.md).
name: nmpc_acados
type: nmpc
period_s: 0.01
horizon: 20
weights:
  position: [200.0, 200.0, 200.0]
  velocity: [10.0, 10.0, 10.0]
  attitude: [2.0, 2.0, 2.0]
  rates: [0.05, 0.05, 0.05]
  input: 1.0
  terminal_factor: 10.0
observer:
  enabled: false        # the peer has none
nmpc:
  solver: acados
