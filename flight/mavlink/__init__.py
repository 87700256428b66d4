"""The MAVLink boundary of the offboard side: the only place where MAVLink and NED/FRD exist.

:mod:`.transport` (UDP, TCP, serial), :mod:`.wire` (frame cutting and the fast codec),
:mod:`.link` (messages in, as the ENU events of :mod:`.events`; setpoints out),
:mod:`.tlog` (the run's packet log), :mod:`.signing` (MAVLink 2 signing keys),
:mod:`.autopilots` (PX4 and ArduPilot modes and conventions), and :mod:`.setup` (the
SETUP phase's requests: streams, parameters).
"""
