"""Offboard quadrotor flight stack over MAVLink.

Plans a path, builds a trajectory, runs a position controller and streams
SET_ATTITUDE_TARGET to a real autopilot or to the bundled emulator
(:mod:`sim_vehicle`).  See the README and docs/ARCHITECTURE.md.
"""

__all__: list[str] = []
