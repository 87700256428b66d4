# A ~0.2 kg nano quadrotor like the seed's KMel Nano+ (lab-scale, motion-capture flown).
name: nano
mass_kg: 0.2
inertia_kg_m2: [1.2e-4, 1.2e-4, 2.2e-4]
arm_length_m: 0.08
max_thrust_n: 4.9            # all four motors at full command (thrust-to-weight 2.5)
thrust_model_factor: 0.3     # PX4 THR_MDL_FAC: F = Fmax * ((1 - k) u + k u^2)
motor_time_constant_s: 0.02
yaw_torque_per_thrust_m: 0.006
drag_coefficient_n_s_m: [0.02, 0.02, 0.03]
attitude_time_constant_s: 0.06
limits:
  max_tilt_deg: 35.0
  max_speed_m_s: 3.0
  thrust_margin: 0.8         # plan to use at most 80 % of max thrust
flight_volume_m: [-3.0, 3.0, -3.0, 3.0, 0.0, 3.0]
controller:                  # the seed's PD law with its hardware gains (Table III, quadrotor row)
  kind: pd
  gains: seed_hardware
