# The zig-zag flown fast (peak tilt 27 degrees), where the seed's small-angle PD law loses
# height in every turn (it does not raise thrust by 1/cos(tilt)); compare with the other
# controller's file: same trajectory, same emulator seed.
name: trajectory4_zigzag_fast_pd
description: Zig-zag at 1.6 m/s average (27 deg peak tilt), min-snap, pd controller.
vehicle: nano
controller: {kind: pd, gains: seed_hardware}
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
  kind: minsnap
  speed_m_s: 1.6
hold_s: 2.0
