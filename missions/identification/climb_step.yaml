# Identification: the vertical loop (the stack's gains, thrust path, motors and the pose flown on).
# Take off to 1.0 m, settle, then the reference height steps up 0.5 m for 4 s and back.
# benchmarks/fidelity.py measures the height reached (rise time, overshoot) on the emulator and on
# the firmware.
name: climb_step
description: Hover at 1.0 m and answer a 0.5 m climb step (vertical step response).
vehicle: nano
controller: vehicle
route:
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0]
trajectory:
  kind: quintic
  segment_time_s: 3.0
hold_s: 12.0
excitation:
  kind: climb_step
  start_s: 6.0
  duration_s: 4.0
  amplitude_m: 0.5
