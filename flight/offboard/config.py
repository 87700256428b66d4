"""How the offboard loop is told to fly: timing and safety settings, and how to treat the vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flight.excitation import ExcitationSpec

__all__ = ["FlightConfig", "PathCheck", "SafetyOptions"]

PathCheck = Callable[[NDArray[np.float64]], "str | None"]
"""The map's word on a path, ``(N, 3)`` corners ENU m: why it would hit an obstacle, or None."""


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """Timing and safety settings of the offboard loop (all times in s, on the flight clock).

    ``connect_timeout_s`` is on the wall clock.  ``preflight_timeout_s`` bounds
    the wait for mocap poses, ``autopilot_pose_timeout_s`` the wait for the
    autopilot's estimate to appear (ArduPilot's EKF takes 20-40 s from a cold
    start), ``armable_timeout_s`` the wait for its pre-arm checks and for a
    mode or arm answered TEMPORARILY_REJECTED (asked again every
    ``rejected_retry_s``).  A DISARM refused while the autopilot's land
    detector catches up is asked again after 0.5, 1, 2, 4 ... s, for up to
    ``disarm_timeout_s``.
    """

    pose_timeout_s: float = 0.5
    link_timeout_s: float = 3.0
    connect_timeout_s: float = 10.0
    preflight_timeout_s: float = 10.0
    preflight_poses: int = 10
    stream_before_offboard_s: float = 0.5
    command_timeout_s: float = 0.5
    command_retries: int = 3
    hold_s: float = 2.0
    takeoff_speed_m_s: float = 0.5
    land_speed_m_s: float = 0.3
    landed_confirm_s: float = 0.3
    expected_pose_rate_hz: float = 100.0
    wall_silence_timeout_s: float = 5.0
    geofence_margin_m: float = 0.5
    min_battery_pct: float = 20.0
    armable_timeout_s: float = 60.0
    max_pose_jump_m: float = 0.2
    min_pose_rate_fraction: float = 0.5
    forward_rate_hz: float = 50.0
    link_lost_wait_s: float = 10.0
    climb_gain_1_s: float = 1.5
    status_rate_hz: float = 2.0
    land_timeout_s: float = 10.0
    setup_timeout_s: float = 30.0
    max_floor_offset_m: float = 2.0
    preflight_window_s: float = 0.5
    settled_window_s: float = 1.0
    settled_spread_m: float = 0.03
    autopilot_pose_timeout_s: float = 90.0
    disarm_timeout_s: float = 30.0
    failsafe_land_timeout_s: float = 120.0
    liftoff_timeout_s: float = 10.0
    rejected_retry_s: float = 1.0
    countdown_after_s: float = 2.0
    countdown_every_s: float = 5.0
    excitation: ExcitationSpec | None = None
    """An identification step on top of the mission (:mod:`flight.excitation`)."""
    hold_heading: bool = False
    """Fly the heading the vehicle stands at on take-off instead of the trajectory's (a mission
    that names no ``trajectory.yaw_rad``). PX4 SITL's EKF2 lost its horizontal estimate after 4
    of 8 take-offs that turned the vehicle 90 deg from its boot heading, and after none of 4
    that kept it."""
    attitude_offset_compensation: bool = False
    """Learn the tilt the autopilot holds off its commands from the mocap's attitude and cancel it
    (:mod:`flight.control.attitude_offset`); nothing is learned with the autopilot's estimate as pose."""
    estimate_bias_noise_m_s2_per_sqrt_s: float | None = None
    """With the autopilot's estimate as pose, the learned bias's random walk (None: the
    estimator's default; :attr:`flight.mission.ControllerSpec.estimate_bias_noise_m_s2_per_sqrt_s`)."""
    saturated_abort_s: float = 2.0
    """Commands held at the tilt or thrust limit this long without a break, with the pose at least
    ``saturated_abort_error_m`` from the reference, end the mission: the vehicle cannot follow."""
    saturated_abort_error_m: float = 0.3
    saturated_watch_s: float = 0.5
    """After this long at a limit, a pose whose speed changed by less than a tenth of what the
    commands asked for (at least 1 m/s) is taken as frozen: the flight fails safe as on a lost pose."""


@dataclass(frozen=True, slots=True)
class SafetyOptions:
    """How to treat the vehicle: autopilot family, pose source, fence, dry run.

    Attributes
    ----------
    autopilot:
        ``auto`` (from HEARTBEAT.autopilot), ``px4`` or ``ardupilot``.
    pose_source:
        ``mocap`` (ATT_POS_MOCAP/ODOMETRY on the link or the pose port) or
        ``autopilot`` (LOCAL_POSITION_NED + ATTITUDE_QUATERNION of the vehicle).
    forward_mocap:
        Forward each mocap pose to the autopilot's estimator (PX4 ODOMETRY
        with estimator VISION; ArduPilot VISION_POSITION_ESTIMATE).
    dry_run:
        Do everything except switching mode and arming; say what would happen.
    geofence_m:
        ``(x0, x1, y0, y1, z0, z1)`` ENU bounds the fence is built from (the
        world's bounds or the vehicle's flight volume); ``None`` disables it.
    ardupilot_thrust:
        ``thrust`` (set GUID_OPTIONS bit 3) or ``climb_rate`` (keep
        ArduPilot's default meaning and map to it).
    path_check:
        The mission's map, asked before arming whether the take-off from where
        the vehicle rests is clear (:mod:`flight.offboard.takeoff`); ``None``
        when the mission has no map.
    """

    autopilot: str = "auto"
    pose_source: str = "mocap"
    forward_mocap: bool = False
    dry_run: bool = False
    geofence_m: tuple[float, float, float, float, float, float] | None = None
    ardupilot_thrust: str = "thrust"
    path_check: PathCheck | None = None
