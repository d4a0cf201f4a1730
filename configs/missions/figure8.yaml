# Figure of eight (lemniscate of Gerono), 4 m x 2 m: x = 2 sin(w t), y = sin(2 w t), at 2 m
# altitude. Peak speed 3 m/s at the crossing: |v| = w sqrt(4 cos^2 + 4 cos^2 2wt) <= 2 sqrt(2) w,
# so w = 3 / (2 sqrt 2) = 1.0607 rad/s (period 5.924 s). 3 periods after a 3 s ramp-in.
name: figure8
description: "lemniscate 4 m x 2 m, peak 3 m/s, 2 m altitude, 3 periods, 3 s ramp-in"
duration_s: 19.271
yaw_deg: 0
trajectory:
  type: harmonic
  ramp_in_s: 3.0
  x: {terms: [{amplitude_m: 2.0, frequency_hz: 0.16882, phase_deg: 0}]}
  y: {terms: [{amplitude_m: 1.0, frequency_hz: 0.33764, phase_deg: 0}]}
  z: {offset_m: -2.0}
