# Horizontal circle, radius 2 m at 4 m/s (centripetal 8 m/s^2, ~39 deg of bank), 2 m altitude,
# 3 laps. Smooth ramp-in: the speed rises from rest over 3 s (path delayed 1.5 s), so the
# mission lasts 3 laps (3 x pi s) + 1.5 s. Starts at (2, 0, -2) NED at rest.
name: circle_fast
description: "r = 2 m, 4 m/s, 2 m altitude, 3 laps, 3 s ramp-in"
duration_s: 10.925
yaw_deg: 0
trajectory:
  type: harmonic
  ramp_in_s: 3.0
  x: {terms: [{amplitude_m: 2.0, frequency_hz: 0.3183098861837907, phase_deg: 90}]}
  y: {terms: [{amplitude_m: 2.0, frequency_hz: 0.3183098861837907, phase_deg: 0}]}
  z: {offset_m: -2.0}
