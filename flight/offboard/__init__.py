"""The flight itself: the phase machine that flies one mission over one link.

:mod:`.machine` (the table of phases, the watchdogs and the control loop),
:mod:`.preflight` (the pose stream's and the vehicle's checks before arming),
:mod:`.clock` (real time: the host's monotonic clock or the vehicle's stamps).
"""
