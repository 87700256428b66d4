# ArduCopter SITL's built-in "quad" model (the firmware in ../shared/firmware, ArduPilot master
# 90700977c553, Copter 4.7.0-dev, started with --model quad). Numbers are the running firmware's
# parameters (PARAM_REQUEST_LIST) or the SITL model's defaults: libraries/SITL/SIM_Frame.h
# (struct Model), SIM_Frame.cpp (Frame::init) and SIM_Motor.cpp (Motor::calc_thrust).
name: arducopter_sitl
mass_kg: 3.0                     # SIM_Frame.h Model::mass
inertia_kg_m2: [0.02297, 0.02297, 0.04594]  # Frame::init with no inertia given: Ixx = Iyy = m*0.25*(d/2)^2,
                                 # Izz = m*0.5*(d/2)^2, d = Model::diagonal_size 0.35 m
arm_length_m: 0.175              # diagonal_size / 2. NB "quad" is the + frame (FRAME_TYPE 0,
                                 # quad_plus_motors); this schema assumes X
max_thrust_n: 75.436             # m g / MOT_THST_HOVER = 3.0*9.80665/0.39: Model::hoverThrOut 0.39 is the
                                 # thrust fraction at hover, v_max = v_hover/sqrt(hoverThrOut) in Frame::init
thrust_model_factor: 0.0         # SIM_Motor thrust ~ (1-e)c + e c^2 with e = MOT_THST_EXPO 0.65, but ArduPilot's
                                 # motor output inverts that expo: a GUID_OPTIONS bit-3 thrust is linear in N
motor_time_constant_s: 0.007     # no lag in SIM_Motor, only Model::slew_max 150 /s (0 to 1 in 6.7 ms)
yaw_torque_per_thrust_m: 0.016   # not a SITL parameter (SIM_Motor scales yaw torque by command, not thrust);
                                 # a typical 10-inch-prop value, as px4_quad
drag_coefficient_n_s_m: [0.8, 0.8, 0.1]  # low-speed linearisation: momentum drag Model::mdrag_coef 0.2 *
                                 # sqrt(T rho A) = 0.2*sqrt(29.4*1.156*0.385) = 0.72 N/(m/s) horizontal at hover,
                                 # plus body drag 0.5*rho*areaCd*v^2 (areaCd 0.175 m^2 from refSpd 15.08 m/s at
                                 # refAngle 45 deg): 0.10 N at 1 m/s, the only vertical term
attitude_time_constant_s: 0.22   # 1 / ATC_ANG_RLL_P (= ATC_ANG_PIT_P = 4.5 1/s); ATC_INPUT_TC 0.15 s shapes inputs
limits:
  max_tilt_deg: 30.0             # ANGLE_MAX 3000 cdeg
  max_speed_m_s: 3.0
  thrust_margin: 0.8             # thrust-to-weight 1/0.39 = 2.56
flight_volume_m: [-5.0, 5.0, -5.0, 5.0, 0.0, 5.0]
controller:
  # Tuned on this firmware (ArduCopter SITL, --speedup 10, its estimate as pose). The learned
  # bias cancels what GUID_OPTIONS bit 3 thrust and MOT_THST_HOVER leave off (a 5 cm sag in hover
  # with the seed's law) and the momentum drag.
  kind: pd
  gains: {kp: [6, 6, 8], kd: [4, 4, 5]}
  bias_compensation: true
  # With mocap: learn the tilt the autopilot holds off its commands and cancel it. EKF3 holds its
  # tilt (with mocap in the loop the six seed missions flew the same with it and without), but the
  # learned bias above alone would pull the vehicle g * 3 deg / kp (8.6 cm at this kp 6) when the
  # mocap's body frame sits 3 deg off the vehicle's; with both, the misalignment cancels
  # (tests/e2e/test_fault_flights.py, on the nano).
  attitude_offset_compensation: true
