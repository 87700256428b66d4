# Random search over the PD position gains on the zig-zag, 12 samples x 2 seeds.
name: zigzag-random-kp
missions: [../trajectory4_zigzag_fast_pd.yaml]
random:
  samples: 12
  seed: 7
  params:
    controller.gains.kp[0]: {uniform: [6.0, 20.0]}
    controller.gains.kp[1]: {uniform: [6.0, 20.0]}
    emulator.mocap.position_noise_m: {log_uniform: [0.0005, 0.005]}
seeds: [0, 1]
limits:
  flight_wall_s: 180
