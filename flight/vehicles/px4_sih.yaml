# PX4 SITL's built-in SIH quadrotor, airframe 10040 sihsim_quadx (the firmware in ../shared/firmware,
# PX4-Autopilot main 02e73e3b6f48). Every number is the running firmware's parameter (read back
# with PARAM_REQUEST_LIST) or follows from SIH's model in
# src/modules/simulation/simulator_sih/sih.cpp (Sih::generate_force_and_torques, quadcopter branch).
name: px4_sih
mass_kg: 1.0                     # SIH_MASS
inertia_kg_m2: [0.025, 0.025, 0.03]  # SIH_IXX, SIH_IYY, SIH_IZZ (SIH_IXY/IXZ/IYZ are 0)
arm_length_m: 0.2828             # SIH_L_ROLL = SIH_L_PITCH = 0.2 m is each rotor's offset along a body
                                 # axis (roll moment L_ROLL*T_MAX*(-u0+u1+u2-u3)); centre to rotor = 0.2*sqrt(2)
max_thrust_n: 20.0               # 4 x SIH_T_MAX (5 N per rotor at u = 1): T_B = -T_MAX*(u0+u1+u2+u3)
thrust_model_factor: 0.0         # THR_MDL_FAC 0; SIH's thrust is linear in u (hover u = 9.81/20 = 0.4905,
                                 # while MPC_THR_HOVER stays at its default 0.5)
motor_time_constant_s: 0.05      # SIH_T_TAU: u += dt/T_TAU*(u_sp - u) (Sih::read_motors)
yaw_torque_per_thrust_m: 0.02    # SIH_Q_MAX / SIH_T_MAX = 0.1 N m / 5 N (yaw moment Q_MAX*(u0+u1-u2-u3))
drag_coefficient_n_s_m: [1.0, 1.0, 1.0]  # SIH_KDV: Fa = -KDV * v_air on every world axis
attitude_time_constant_s: 0.25   # 1 / MC_ROLL_P (= MC_PITCH_P = 4.0 1/s): PX4's P-only angle loop
limits:
  max_tilt_deg: 35.0             # below MPC_TILTMAX_AIR 45, as the other profiles
  max_speed_m_s: 3.0
  thrust_margin: 0.8             # plan at most 16 N of 20 N (thrust-to-weight only 2.04)
flight_volume_m: [-5.0, 5.0, -5.0, 5.0, 0.0, 5.0]
controller:
  # Tuned on this firmware (PX4 SITL SIH, --speed 5, its estimate as pose): PX4's angle loop
  # (MC_ROLL_P 4, tau 0.25 s) leaves room for about half the seed's stiffness; kp 10 / kd 7
  # oscillated with growing amplitude. The learned bias cancels MPC_THR_HOVER's 0.5 against
  # SIH's true 0.4905 and SIH_KDV's 1 N per m/s of drag, which otherwise lag 5-7 cm on the helix.
  kind: pd
  gains: {kp: [6, 6, 8], kd: [4, 4, 5]}
  bias_compensation: true
  # SIH_KDV's drag is 1 m/s^2 per m/s on this 1 kg airframe: at the seed trajectories' 1 m/s it
  # lagged the reference by drag v / kp, 13-16 cm, which a constant learned bias cannot follow
  # through a turn. Cancelled from drag_coefficient_n_s_m above (and expected by the estimator).
  drag_compensation: true
  # With mocap in the loop PX4's EKF2 held roll 1-2 deg off the truth for seconds at a time (its
  # accelerometer-bias and tilt estimates trade in a hover, within EKF2_ABL_LIM 0.4 m/s^2): the
  # vehicle flew the command plus that. Learned from the mocap's attitude and cancelled.
  attitude_offset_compensation: true
  # MC_ROLL_P's 0.25 s loop follows a tilt command late: the lead asks for more tilt while the
  # command changes, so that the tilt flown follows as a 0.05 s loop would (flight.control.controllers.
  # AttitudeLead). On this firmware with its estimate as pose it cut the helix's and zig-zag's
  # x / y errors by a third to a half, for roll commands 20 % livelier.
  attitude_lead: true
  # With its estimate as pose, what the commands miss changes faster than the default 0.1 m/s^2 per
  # sqrt(s) lets the learned bias follow (EKF2's estimate moves with SIH's GNSS noise): learning
  # it at 8 on this firmware took the slow helix's x / y / z from 1.9 / 1.3 / 1.4 cm to
  # 1.2-1.3 / 1.0 / 0.7 cm and the zig-zag's x from 2.0 to 1.2-1.4 cm; 5 gave 1.2-1.4 and 1.3-1.4
  # cm, 12 no better (1.25 and 1.35-1.47 cm).
  # The cost: roll commands of sd 7.7-8.4 deg (was 5.4) and thrust of sd 1.1-1.6 N (was 0.35),
  # while the roll flown stays within 0.5 deg of its sd without it. The bias is cancelled after the
  # lead, not led (flight.control.controllers).
  estimate_bias_noise_m_s2_per_sqrt_s: 8
