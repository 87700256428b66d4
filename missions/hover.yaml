# The seed's experiment 1: take off and hover at z = 1.9 m.
name: hover
description: Take off from the floor and hover at 1.9 m (seed Fig. 1, Table I row "Hover").
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 1.9]
trajectory:
  kind: quintic
  segment_time_s: 5.0
hold_s: 30.0
