# Lissajous (paper Fig. 2; sizes ours, fixed): x and y in a 1:2 frequency ratio
# (a figure of eight, 4 m x 4 m), z oscillating 0.5 m about 1.5 m altitude; 40 s (2 periods).
# Peak speeds: x 0.63 m/s, y 1.26 m/s, z 0.16 m/s. Starts at (0, 0, -1.5) NED, at rest:
# speed ramps in over 4 s (path delayed 2 s), so 42 s cover the 2 periods.
name: lissajous
description: "x = 2 sin(w t), y = 2 sin(2 w t), z = -1.5 - 0.5 sin(w t), w = 2 pi / 20 s"
duration_s: 42.0
yaw_deg: 0
trajectory:
  type: harmonic
  ramp_in_s: 4.0          # start from rest: speed ramps in smoothly over 4 s (path lags 2 s)
  x: {terms: [{amplitude_m: 2.0, frequency_hz: 0.05, phase_deg: 0}]}
  y: {terms: [{amplitude_m: 2.0, frequency_hz: 0.10, phase_deg: 0}]}
  z: {offset_m: -1.5, terms: [{amplitude_m: -0.5, frequency_hz: 0.05, phase_deg: 0}]}
