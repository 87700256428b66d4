# The seed's experiment 2 (Go2WayPt): one quintic segment from a hover point to a goal.
name: go2waypoint
description: Straight line from the current hover point to one waypoint, one quintic (seed Fig. 2).
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  waypoints:
    - [0.0, 0.0, 1.0]
    - [1.2, 0.8, 1.5]
trajectory:
  kind: quintic
  segment_time_s: 3.3
hold_s: 2.0
