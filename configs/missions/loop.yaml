# Vertical loop in the x-z plane, radius 1.5 m at 5 m/s (centripetal 16.7 m/s^2): the vehicle
# is inverted at the top (the report's max_tilt_deg ~ 180). The bottom of the loop is at 1.5 m
# altitude, the top at 4.5 m. x = 1.5 sin(w s), z = -3 + 1.5 cos(w s), w = 5 / 1.5 rad/s
# (0.5305 Hz, 1.885 s per loop), 2 loops after a 2 s ramp-in from rest at the bottom.
name: loop
description: "vertical loop, r = 1.5 m, 5 m/s, 2 loops, inverted at the top"
duration_s: 4.77
yaw_deg: 0
trajectory:
  type: harmonic
  ramp_in_s: 2.0
  x: {terms: [{amplitude_m: 1.5, frequency_hz: 0.5305164769729845, phase_deg: 0}]}
  z: {offset_m: -3.0, terms: [{amplitude_m: 1.5, frequency_hz: 0.5305164769729845, phase_deg: 90}]}
