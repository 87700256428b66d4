"""Trajectories through waypoints: the piecewise polynomial a flight samples (:mod:`.piecewise`),
the generators that fit one through waypoints (:mod:`.polynomials`: quintic, C2 cubic, minimum
snap) and their timing against the vehicle's limits (:mod:`.timing`).

Pure: no MAVLink, no sockets, no clocks, no files.
"""
