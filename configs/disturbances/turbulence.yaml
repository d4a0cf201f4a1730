# Dryden-type turbulence at low altitude (MIL-F-8785C low-altitude scales for h ~ 2 m:
# L_u = L_v ~ 16 m, L_w = h = 2 m), moderate intensity, 3 m/s mean wind from the north
# (airspeed for the time constants L / V). Force = k_t * (mean + gust) with the vehicle's k_t.
kind: turbulence
sigma_m_s: [1.5, 1.5, 0.8]
length_scale_m: [16.0, 16.0, 2.0]
airspeed_m_s: 3.0
mean_wind_ned_m_s: [3.0, 0.0, 0.0]
