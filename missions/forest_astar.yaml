# Planned mission: A* on the forest world from a start to a goal (no waypoint list), the path
# simplified by line of sight, then a min-snap trajectory checked against the inflated map.
name: forest_astar
description: Weave through a forest of pillars.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  world: worlds/forest.yaml
  start: [-2.6, -0.2, 1.2]
  goal: [2.6, 0.4, 1.5]
  planner: astar
  resolution_m: 0.1
  margin_m: 0.2
filter: {method: line_of_sight}
trajectory:
  kind: minsnap
  speed_m_s: 0.6
hold_s: 1.0
