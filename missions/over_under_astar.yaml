# Planned mission: A* on the over_under world from a start to a goal (no waypoint list), the path
# simplified by line of sight, then a min-snap trajectory checked against the inflated map.
name: over_under_astar
description: Over the first barrier, under the second.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  world: worlds/over_under.yaml
  start: [-2.5, 0.0, 1.2]
  goal: [2.5, 0.0, 1.2]
  planner: astar
  resolution_m: 0.1
  margin_m: 0.2
filter: {method: line_of_sight}
trajectory:
  kind: minsnap
  speed_m_s: 0.6
hold_s: 1.0
