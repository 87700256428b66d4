# Tune the geometric controller (with integral action) of the nano profile over the seed
# missions, at the emulator's default noise, seeds 0-4.  Produced flight/vehicles/nano_tuned_geometric.yaml:
#   flight tune missions/tuning/nano_geometric.yaml --out logs/tune/nano_geometric
missions: [../hover.yaml, ../go2waypoint.yaml, ../trajectory1.yaml, ../trajectory2.yaml,
           ../trajectory3_helix_slow.yaml, ../trajectory4_zigzag_quintic.yaml]
seeds: [0, 1, 2, 3, 4]
set:
  controller.kind: geometric
  controller.integral: {ki: [0.0, 0.0, 4.0], limit_m_s2: 2.0}   # the geometric controller's defaults
params:                       # start (trial 0): the seed's kp 11 / kd 6 and the default integral
  kp_xy: {paths: ["controller.gains.kp[0]", "controller.gains.kp[1]"], low: 4, high: 60, log: true}
  kp_z:  {path: "controller.gains.kp[2]", low: 4, high: 60, log: true}
  kd_xy: {paths: ["controller.gains.kd[0]", "controller.gains.kd[1]"], low: 2, high: 25, log: true}
  kd_z:  {path: "controller.gains.kd[2]", low: 2, high: 25, log: true}
  ki_xy: {paths: ["controller.integral.ki[0]", "controller.integral.ki[1]"], low: 0, high: 20}
  ki_z:  {path: "controller.integral.ki[2]", low: 0, high: 30}
trials: 30
sampler: tpe
sampler_seed: 0
workers: 2
limits: {flight_wall_s: 300}
profile_name: nano_tuned_geometric
