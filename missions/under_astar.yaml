# Planned mission that starts where a simulator rests its vehicle (the origin: PX4 SIH and
# ArduCopter SITL both do): A* from above the origin, under the over_under world's hanging
# barrier, to the far side; the path simplified by line of sight, then a min-snap trajectory
# checked against the inflated map. The firmware tests fly it as their planned mission.
name: under_astar
description: From above the origin, under a hanging barrier.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  world: worlds/over_under.yaml
  start: [0.0, 0.0, 1.0]
  goal: [2.5, 0.0, 1.2]
  planner: astar
  resolution_m: 0.1
  margin_m: 0.2
filter: {method: line_of_sight}
trajectory:
  kind: minsnap
  speed_m_s: 0.6
hold_s: 1.0
