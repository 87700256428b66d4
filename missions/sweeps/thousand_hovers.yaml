# 1000 short lockstep hovers: 4 controllers x 5 mocap noise levels x 50 seeds.
name: thousand
missions: [../hover.yaml]
controllers:
  - seed_hardware
  - seed_simulation
  - {kind: geometric, gains: seed_hardware}
  - {kind: pd, gains: {kp: [15, 15, 15], kd: [7, 7, 7]}}
grid:
  emulator.mocap.position_noise_m: [0.0005, 0.001, 0.002, 0.004, 0.008]
seeds: {count: 50, start: 0}
set:
  hold_s: 1.0
  trajectory.segment_time_s: 1.5
limits:
  flight_wall_s: 120
