# The seed's hover under its two PD gain sets and the geometric controller,
# across mocap latencies and 3 noise seeds: 3 x 3 x 3 = 27 short flights.
name: hover-gains
missions: [../hover.yaml]
controllers:
  - seed_hardware                          # Table III hardware gains (11 / 6)
  - seed_simulation                        # Table III simulation gains (22/22/200, 10/10/50)
  - {kind: geometric, gains: seed_hardware}
grid:
  emulator.mocap.latency_s: [0.0, 0.01, 0.03]
seeds: {count: 3, start: 0}
set:
  hold_s: 5.0                              # a 10 s flight instead of the mission's 30 s hold
limits:
  flight_wall_s: 120
