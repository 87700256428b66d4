# The seed's experiment 4 (Trajectory 2): many straight lines with sharp corners, quintic
# (zero velocity at every corner).  The seed lost Vicon tracking at 28 s and 43 s; the
# emulator drops the pose stream at the same simulated times.
name: trajectory2
description: Sharp-cornered path, quintic through every corner, with the seed's two mocap losses.
vehicle: nano
controller: vehicle     # nano: the seed's PD law with its hardware gains (Table III)
route:
  waypoints:
    - [0.0, 0.0, 1.0]
    - [1.5, 0.0, 1.0]
    - [1.5, 1.5, 1.0]
    - [0.0, 1.5, 1.5]
    - [0.0, 0.0, 1.5]
    - [1.5, 0.0, 2.0]
    - [1.5, 1.5, 2.0]
    - [-1.0, 1.5, 1.2]
    - [-1.0, -1.0, 1.2]
    - [1.0, -1.0, 0.8]
    - [1.0, 0.5, 0.8]
    - [-0.5, 0.5, 1.4]
    - [0.0, 0.0, 1.0]
filter: {method: seed, epsilon: 0.01}
trajectory:
  kind: quintic
  speed_m_s: 0.3
hold_s: 3.0
emulator:
  seed: 4
  mocap:
    scheduled_dropouts: [[28.0, 0.3], [43.0, 0.3]]
