# A wall across the room with one 0.8 m square window (0.4 m clear after the 0.2 m margin).
# Suggested mission: start [-2.0, -1.5, 1.0] -> goal [2.0, 1.5, 1.6].
name: window
description: a full-width wall at x = 0 with a window centred at y = 0.5 m, z = 1.5 m
bounds_m: [-3.0, 3.0, -3.0, 3.0, 0.0, 3.0]
blocks:
  - extents_m: [-0.1, 0.1, -3.0, 3.0, 0.0, 1.1]   # below the window
    color: [0.5, 0.5, 0.5]
  - extents_m: [-0.1, 0.1, -3.0, 3.0, 1.9, 3.0]   # above the window
    color: [0.5, 0.5, 0.5]
  - extents_m: [-0.1, 0.1, -3.0, 0.1, 1.1, 1.9]   # left of the window
    color: [0.5, 0.5, 0.5]
  - extents_m: [-0.1, 0.1, 0.9, 3.0, 1.1, 1.9]    # right of the window
    color: [0.5, 0.5, 0.5]
