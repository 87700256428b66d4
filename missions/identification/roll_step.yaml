# Identification: the autopilot's attitude loop. Take off to 1.5 m, settle, then ask for a roll
# doublet (+6 deg for 0.8 s, -6 deg for 0.8 s) in place of the position controller's roll, and
# hold again. benchmarks/fidelity.py measures the roll reached against the roll asked for (rise
# time, overshoot) on the emulator and on the firmware.
name: roll_step
description: Hover at 1.5 m and answer a 6 deg roll doublet (attitude-loop step response).
vehicle: nano
controller: vehicle
route:
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 1.5]
trajectory:
  kind: quintic
  segment_time_s: 4.0
hold_s: 8.0
excitation:
  kind: roll_step
  start_s: 7.0
  duration_s: 0.8
  amplitude_deg: 6.0
