# simbridge's defaults (the same as running without --sim-config): PX4 SITL home, perfect
# telemetry. Copy this file to change the home or to add telemetry noise / latency.
home:
  lat_deg: 47.397742     # PX4_HOME_LAT
  lon_deg: 8.545594      # PX4_HOME_LON
  alt_m: 488.0           # PX4_HOME_ALT, AMSL
telemetry:
  pos_noise_m: 0.0       # 1-sigma Gaussian noise on reported position
  vel_noise_m_s: 0.0
  att_noise_rad: 0.0
  gyro_noise_rad_s: 0.0
  latency_ms: 0          # reported state is this old (whole ms, <= 500)
