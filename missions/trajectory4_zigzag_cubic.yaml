# The seed's experiment 6 (Trajectory 4): a zig-zag with sharp turns, flown with the
# cubic trajectory. The seed found the cubic smooths the corners while the quintic visits each
# waypoint closely with zero velocity; at higher speeds it reached the actuation limits.
name: trajectory4_zigzag_cubic
description: Zig-zag, cubic (C), seed Fig. 7.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  waypoints:
    - [-2.0, -2.0, 1.0]
    - [-1.5, 1.5, 1.3]
    - [-0.5, -1.5, 1.6]
    - [0.0, 1.5, 1.9]
    - [0.5, -1.5, 1.6]
    - [1.5, 1.5, 1.3]
    - [2.0, -2.0, 1.0]
filter: {method: chord}
trajectory:
  kind: cubic
  speed_m_s: 0.6
hold_s: 2.0
