# Tune px4_sih's PD controller on the emulator's PX4 SIH flavour (its firmware model: the EKF's
# wandering estimate, MPC_THR_HOVER 0.5, the attitude loop's delay), flying the autopilot's
# estimate as pose, as PX4 SITL is flown in tests/firmware; then check the result on the firmware.
#   flight tune missions/tuning/px4_sih_pd.yaml --out logs/tune/px4_sih_pd
missions: [../hover.yaml, ../go2waypoint.yaml, ../trajectory1.yaml, ../trajectory2.yaml,
           ../trajectory3_helix_slow.yaml, ../trajectory4_zigzag_quintic.yaml]
seeds: [0, 1, 2]
set:
  vehicle: px4_sih
  controller.kind: pd
fly: {autopilot: px4, pose_source: autopilot}
params:                       # start (trial 0): the profile's kp 6 / 8, kd 4 / 5
  kp_xy: {paths: ["controller.gains.kp[0]", "controller.gains.kp[1]"], low: 3, high: 20, log: true}
  kp_z:  {path: "controller.gains.kp[2]", low: 4, high: 30, log: true}
  kd_xy: {paths: ["controller.gains.kd[0]", "controller.gains.kd[1]"], low: 2, high: 12, log: true}
  kd_z:  {path: "controller.gains.kd[2]", low: 2, high: 15, log: true}
trials: 30
sampler: tpe
sampler_seed: 0
workers: 2
limits: {flight_wall_s: 300}
profile_name: px4_sih_tuned
