# Produced by: flight tune missions/tuning/nano_geometric.yaml --out logs/tune/nano_geometric --workers 1
#   (run with --trials 30, stopped by SIGTERM after 20 finished trials for time, then resumed with
#   --trials 20 --resume to write this file; trial 0 was cut short by an earlier stop and flown again as trial 1).
# Checked against the seed's gains by: python -m benchmarks.tuned_vs_seed (README, Tuning).
# nano_tuned_geometric: the nano profile with its controller tuned by flight tune.
# Spec: nano_geometric.yaml; command: flight tune missions/tuning/nano_geometric.yaml --out logs/tune/nano_geometric --trials 20
# Best of 20 finished trials: trial 15, objective 1.157 mm (mean Table I average over 6 missions x seeds [0, 1, 2, 3, 4]).
#   go2waypoint: 1.225 mm
#   hover: 0.953 mm
#   trajectory1: 1.420 mm
#   trajectory2: 1.058 mm
#   trajectory3_helix_slow: 1.068 mm
#   trajectory4_zigzag_quintic: 1.216 mm
# Tuned values: kp_xy = 29.4086, kp_z = 33.9388, kd_xy = 10.4855, kd_z = 5.43743, ki_xy = 16.1553, ki_z = 2.50274.
# Flies every mission that says `controller: vehicle`: flight fly MISSION --vehicle THIS_FILE
name: nano_tuned_geometric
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
  kind: geometric
  gains:
    kp: [29.408580216867858, 29.408580216867858, 33.938778338567666]
    kd: [10.485499989786838, 10.485499989786838, 5.437428404620884]
  integral:
    ki: [16.155314894745, 16.155314894745, 2.5027392127284847]
    limit_m_s2: 2.0
