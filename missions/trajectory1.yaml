# The seed's experiment 3 (Trajectory 1): go to the start of a straight line, then along it;
# two quintic segments of 3 s each, zero velocity at 0, 3 and 6 s (seed Fig. 3).
name: trajectory1
description: Two straight quintic segments of 3 s (to the line's start, then to its end).
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  waypoints:
    - [0.0, 0.0, 1.0]
    - [-0.5, -1.0, 1.2]
    - [1.5, 1.0, 1.6]
filter: {method: seed, epsilon: 0.01}
trajectory:
  kind: quintic
  segment_time_s: 3.0
hold_s: 3.0
