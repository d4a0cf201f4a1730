# An "X" quadrotor after the 3DR Iris model of PX4's Gazebo-classic SITL (models/iris/iris.sdf):
# mass 1.5 kg, inertia 0.029125 / 0.029125 / 0.055225 kg m^2, motorConstant 5.84e-6 N s^2,
# momentConstant 0.06 (so k_m = 0.06 * k_f), maxRotVelocity 1100 rad/s, rotors at x = +-0.13 m,
# y = +-0.22 m (front) / +-0.20 m (rear), motor timeConstantUp 0.0125 s (we use one lag for up
# and down). Rotor inertia from a 5 g, 0.128 m radius blade; drag coefficients are our own
# estimates (the SDF models rotor drag differently), scaled from the paper's vehicle by mass.
# Motor order is PX4's quad-X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
name: iris_x
source: "PX4 Gazebo-classic iris.sdf (see comments); drag estimated"
mass_kg: 1.5
gravity_m_s2: 9.81
inertia_kg_m2: [0.029125, 0.029125, 0.055225]
rotor_inertia_kg_m2: 2.7e-5
arm_length_m: 0.255          # distance of the front rotors from the centre
drag_translational_N_s_m: [0.23, 0.23, 0.35]
drag_rotational_N_m_s: [0.01, 0.01, 0.015]
motor:
  k_f_N_s2: 5.84e-6
  k_m_N_m_s2: 3.504e-7
  omega_min_rad_s: 0.0
  omega_max_rad_s: 1100.0
  time_constant_s: 0.0125
rotors:
  - {position_frd_m: [0.13, 0.22, 0.0], spin: -1}    # 1 front-right, CCW
  - {position_frd_m: [-0.13, -0.20, 0.0], spin: -1}  # 2 rear-left,   CCW
  - {position_frd_m: [0.13, -0.22, 0.0], spin: 1}    # 3 front-left,  CW
  - {position_frd_m: [-0.13, 0.20, 0.0], spin: 1}    # 4 rear-right,  CW
