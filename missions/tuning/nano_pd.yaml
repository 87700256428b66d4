# Tune the PD controller (the seed's law) of the nano profile over the seed missions,
# at the emulator's default noise, seeds 0-4.  Produced flight/vehicles/nano_tuned_pd.yaml:
#   flight tune missions/tuning/nano_pd.yaml --out logs/tune/nano_pd
missions: [../hover.yaml, ../go2waypoint.yaml, ../trajectory1.yaml, ../trajectory2.yaml,
           ../trajectory3_helix_slow.yaml, ../trajectory4_zigzag_quintic.yaml]
seeds: [0, 1, 2, 3, 4]
set:
  controller.kind: pd
params:                       # start (trial 0): what the missions fly now, the seed's kp 11 / kd 6
  kp_xy: {paths: ["controller.gains.kp[0]", "controller.gains.kp[1]"], low: 4, high: 60, log: true}
  kp_z:  {path: "controller.gains.kp[2]", low: 4, high: 60, log: true}
  kd_xy: {paths: ["controller.gains.kd[0]", "controller.gains.kd[1]"], low: 2, high: 25, log: true}
  kd_z:  {path: "controller.gains.kd[2]", low: 2, high: 25, log: true}
trials: 30
sampler: tpe
sampler_seed: 0
workers: 2
limits: {flight_wall_s: 300}
profile_name: nano_tuned_pd
