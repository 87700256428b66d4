# Planned mission: A* on the window world from a start to a goal (no waypoint list), the path
# simplified by line of sight, then a min-snap trajectory checked against the inflated map.
name: window_astar
description: Pass a wall through its one window.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  world: worlds/window.yaml
  start: [-2.0, -1.5, 1.0]
  goal: [2.0, 1.5, 1.6]
  planner: astar
  resolution_m: 0.1
  margin_m: 0.2
filter: {method: line_of_sight}
trajectory:
  kind: minsnap
  speed_m_s: 0.6
hold_s: 1.0
