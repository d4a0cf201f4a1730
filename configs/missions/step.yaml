# The paper's Table 2 experiment: from hover at 1 m altitude, 1 m steps in x, then y,
# then z (up: -1 m in NED), each given 15 s to settle. Settling time is to a 2 % band.
# The first step comes 6 s after the start so that a previewing MPC (N Ts = 5 s) sees
# every step equally early.
name: step
description: "1 m steps in x, y, z in turn from hover at 1 m (paper Table 2)"
duration_s: 51.0
yaw_deg: 0
trajectory:
  type: steps
  start_ned_m: [0.0, 0.0, -1.0]
  steps:
    - {time_s: 6.0, axis: x, delta_m: 1.0}
    - {time_s: 21.0, axis: y, delta_m: 1.0}
    - {time_s: 36.0, axis: z, delta_m: -1.0}
