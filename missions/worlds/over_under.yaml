# Two full-width barriers: fly over the first (it stops 1.0 m below the ceiling),
# then under the second (it starts 1.0 m above the floor).
# Suggested mission: start [-2.5, 0.0, 1.2] -> goal [2.5, 0.0, 1.2].
name: over_under
description: over a floor-standing barrier at x = -1 m, under a hanging one at x = 1 m
bounds_m: [-3.0, 3.0, -3.0, 3.0, 0.0, 3.0]
blocks:
  - extents_m: [-1.15, -0.85, -3.0, 3.0, 0.0, 2.0]   # floor-standing: go over (2.2-2.8 m clear)
    color: [0.2, 0.5, 0.8]
  - extents_m: [0.85, 1.15, -3.0, 3.0, 1.0, 3.0]     # hanging: go under (0.2-0.8 m clear)
    color: [0.8, 0.3, 0.2]
