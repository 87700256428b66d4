# A ~1.5 kg PX4-class quadrotor frame (450-500 mm class, like the x500 / Iris).
name: px4_quad
mass_kg: 1.5
inertia_kg_m2: [0.029, 0.029, 0.055]
arm_length_m: 0.25
max_thrust_n: 36.8           # thrust-to-weight 2.5
thrust_model_factor: 0.3
motor_time_constant_s: 0.04
yaw_torque_per_thrust_m: 0.016
drag_coefficient_n_s_m: [0.15, 0.15, 0.2]
attitude_time_constant_s: 0.1
limits:
  max_tilt_deg: 35.0
  max_speed_m_s: 5.0
  thrust_margin: 0.8
flight_volume_m: [-10.0, 10.0, -10.0, 10.0, 0.0, 8.0]
