"""Maps and paths: the world and its obstacles (:mod:`.world`), the occupancy grid
(:mod:`.occupancy`), graph search on it (:mod:`.search`: Dijkstra, A*), path
simplification (:mod:`.simplify`) and the seed's waypoint filter (:mod:`.waypoints`).

Pure: no MAVLink, no sockets, no clocks, no files (worlds are read by :mod:`flight.files`).
"""
