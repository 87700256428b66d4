"""Position control: the controllers (:mod:`.controllers`: the seed's PD law, PID, geometric)
and the pose estimator they read (:mod:`.estimation`: a Kalman filter per axis with bias).

Pure: no MAVLink, no sockets, no clocks, no files.
"""
