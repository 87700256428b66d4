# Produced by: flight tune missions/tuning/nano_pd.yaml --out logs/tune/nano_pd --workers 1
#   (run with --trials 30, stopped by SIGTERM after 20 finished trials for time, then resumed with
#   --trials 20 --resume to write this file; trial 0 was cut short by an earlier stop and flown again as trial 1).
# Checked against the seed's gains by: python -m benchmarks.tuned_vs_seed (README, Tuning).
# nano_tuned_pd: the nano profile with its controller tuned by flight tune.
# Spec: nano_pd.yaml; command: flight tune missions/tuning/nano_pd.yaml --out logs/tune/nano_pd --trials 20
# Best of 20 finished trials: trial 12, objective 1.120 mm (mean Table I average over 6 missions x seeds [0, 1, 2, 3, 4]).
#   go2waypoint: 1.089 mm
#   hover: 0.880 mm
#   trajectory1: 1.363 mm
#   trajectory2: 1.072 mm
#   trajectory3_helix_slow: 1.041 mm
#   trajectory4_zigzag_quintic: 1.274 mm
# Tuned values: kp_xy = 29.418, kp_z = 53.4435, kd_xy = 8.83959, kd_z = 21.1895.
# Flies every mission that says `controller: vehicle`: flight fly MISSION --vehicle THIS_FILE
name: nano_tuned_pd
mass_kg: 0.2
inertia_kg_m2: [0.00012, 0.00012, 0.00022]
arm_length_m: 0.08
max_thrust_n: 4.9
thrust_model_factor: 0.3
motor_time_constant_s: 0.02
yaw_torque_per_thrust_m: 0.006
drag_coefficient_n_s_m: [0.02, 0.02, 0.03]
attitude_time_constant_s: 0.06
limits: {max_tilt_deg: 35.0, max_speed_m_s: 3.0, thrust_margin: 0.8}
flight_volume_m: [-3.0, 3.0, -3.0, 3.0, 0.0, 3.0]
controller:
  kind: pd
  gains:
    kp: [29.417958749861352, 29.417958749861352, 53.443529923713086]
    kd: [8.839585200551166, 8.839585200551166, 21.18954099959946]
