"""What a recording holds: its timeline and entity tree, the contract between writer and layout.

:mod:`.recorder` writes these entities, :mod:`.layout` arranges views of
them, and :mod:`.stream` asks a live viewer to follow :data:`TIMELINE`.

Everything that moves is on the ``vehicle_time`` timeline: the flight clock,
that is simulated time in lockstep and the offboard side's clock in real
time (the ``t_s`` column of the samples table).  The entity tree::

    world/bounds            Boxes3D     flight volume (or the map's bounds), static
    world/obstacles         Boxes3D     the map's blocks, static
    world/path              LineStrips3D the planner's path, static
    world/waypoints         Points3D    the filtered waypoints, static
    world/trajectory        LineStrips3D the trajectory curve (plan.json samples), static
    world/flown_path        Points3D    estimated position, one point per tick
    world/vehicle           Transform3D estimated position, attitude from the commanded
                                        roll/pitch and the measured yaw, per tick; axes
    world/vehicle/body      LineStrips3D the X-frame arms, static
    position/{x,y,z}        Scalars     desired, actual (m)
    velocity/{x,y,z}        Scalars     desired, actual (m/s)
    position_error          Scalars     x, y, z, norm of actual - desired (m)
    command/thrust_n        Scalars     commanded collective thrust (N)
    command/thrust_norm     Scalars     normalized thrust sent to the autopilot (0..1)
    command/attitude_rad    Scalars     roll, pitch, yaw commanded; yaw desired, yaw measured
    link/pose_rate_hz       Scalars     poses received over the trailing second
    link/pose_age_s         Scalars     age of the pose the tick used (s)
    link/flags              Scalars     coasting, saturated, failsafe (0/1)
    events                  TextLog     phases, dropouts, failsafes, link counters

The samples table holds the measured yaw but not the measured roll and pitch,
so the posed body shows the commanded tilt (the onboard attitude loop tracks
it within a few tens of milliseconds).
"""

from __future__ import annotations

__all__ = ["AXES", "TIMELINE"]

TIMELINE = "vehicle_time"
"""The timeline of every sample and event: the flight clock, s (simulated time in lockstep)."""
AXES = ("x", "y", "z")
"""The axes of ``position/{x,y,z}`` and ``velocity/{x,y,z}``, in the world frame (ENU)."""
