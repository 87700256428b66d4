# A serpentine maze of full-height walls in the nano's 6 m x 6 m x 3 m lab volume.
# Suggested mission: start [-2.4, -2.4, 1.0] -> goal [2.4, -2.4, 1.0] (walls stop any short cut).
name: maze
description: three full-height walls force an S-shaped route; two stubs narrow the corridors
bounds_m: [-3.0, 3.0, -3.0, 3.0, 0.0, 3.0]
blocks:
  - extents_m: [-1.55, -1.45, -3.0, 1.6, 0.0, 3.0]   # wall 1, gap at the +y end
    color: [0.6, 0.4, 0.2]
  - extents_m: [-0.05, 0.05, -1.6, 3.0, 0.0, 3.0]    # wall 2, gap at the -y end
    color: [0.6, 0.4, 0.2]
  - extents_m: [1.45, 1.55, -3.0, 1.6, 0.0, 3.0]     # wall 3, gap at the +y end
    color: [0.6, 0.4, 0.2]
  - extents_m: [-3.0, -2.35, -0.05, 0.05, 0.0, 3.0]  # stub off the -x wall in corridor 1
    color: [0.8, 0.6, 0.3]
  - extents_m: [-0.75, 0.05, 0.45, 0.55, 0.0, 3.0]   # stub off wall 2 in corridor 2
    color: [0.8, 0.6, 0.3]
  - extents_m: [2.35, 3.0, -0.55, -0.45, 0.0, 3.0]   # stub off the +x wall in corridor 4
    color: [0.8, 0.6, 0.3]
