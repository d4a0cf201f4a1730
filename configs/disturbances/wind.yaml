# Constant horizontal force of 5 % of the vehicle's weight, from the north-east quadrant
# (azimuth 45 deg +- 10 deg drawn from the seed), plus a 2 %-of-weight sinusoidal gust
# along the same direction with a 5 s period and a seeded phase.
kind: wind
force_fraction_of_weight: 0.05
direction_deg: 45
direction_jitter_deg: 10
gust_fraction_of_weight: 0.02
gust_period_s: 5.0
