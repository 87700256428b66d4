"""Trajectories through waypoints: the polynomials (:mod:`.polynomials`: quintic, C2 cubic,
minimum snap) and their timing against the vehicle's limits (:mod:`.timing`).

Pure: no MAVLink, no sockets, no clocks, no files.
"""
