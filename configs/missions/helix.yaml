# Helix (paper Fig. 3; the paper gives no sizes, these are ours and stay fixed):
# radius 2 m about the origin, one turn per 20 s (0.63 m/s), 2 turns in 40 s,
# climbing from 1 m to 3 m altitude at 0.05 m/s. Starts at (2, 0, -1) NED, at rest: the speed
# ramps in over 4 s (a time warp that delays the path by 2 s), so 42 s cover the 2 turns.
name: helix
description: "r = 2 m, 20 s per turn, 2 turns, climb 1 -> 3 m"
duration_s: 42.0
yaw_deg: 0
trajectory:
  type: harmonic
  ramp_in_s: 4.0          # start from rest: speed ramps in smoothly over 4 s (path lags 2 s)
  x: {terms: [{amplitude_m: 2.0, frequency_hz: 0.05, phase_deg: 90}]}
  y: {terms: [{amplitude_m: 2.0, frequency_hz: 0.05, phase_deg: 0}]}
  z: {offset_m: -1.0, rate_m_s: -0.05}
