"""Bundled quadrotor emulator speaking MAVLink over UDP.

Rigid-body dynamics with an onboard attitude loop, motors, PX4-style autopilot
behaviour, and motion-capture-style pose feedback (noise, latency, dropouts).
"""

__all__: list[str] = []
