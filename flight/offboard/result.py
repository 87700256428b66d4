"""What a flight is in and how it ends: phases, outcomes, the samples table and the result.

Plain data, shared by the phase machine, the run log and the sinks.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from flight.trajectory.piecewise import Trajectory

__all__ = ["AIRBORNE", "ANOMALY_KINDS", "BEFORE_ARMING", "FLAG_COASTING", "FLAG_FAILSAFE", "FLAG_SATURATED", "FLYING", "SAMPLE_COLUMNS", "FlightResult", "Outcome", "Phase"]


class Phase(enum.IntEnum):
    """Flight phases (the value is logged in the samples table; values never change meaning)."""

    CONNECT = 0
    PREFLIGHT = 1
    STREAM = 2
    OFFBOARD = 3
    ARM = 4
    TAKEOFF = 5
    TRACK = 6
    HOLD = 7
    LAND = 8
    DISARM = 9
    FAILSAFE_LAND = 10
    DONE = 11
    LINK_LOST = 12
    SETUP = 13
    READY = 14


BEFORE_ARMING = frozenset({Phase.CONNECT, Phase.SETUP, Phase.PREFLIGHT, Phase.READY, Phase.STREAM, Phase.OFFBOARD})


AIRBORNE = frozenset({Phase.TAKEOFF, Phase.TRACK, Phase.HOLD})


FLYING = AIRBORNE | {Phase.LAND}


class Outcome(enum.Enum):
    """How a flight ended; ``.value`` is the message shown to the user."""

    COMPLETED = "mission flown, landed and disarmed"
    INTERRUPTED = "interrupted: landed and disarmed"
    POSE_LOST = "pose lost: the autopilot was switched to LAND"
    LINK_LOST = "link lost: the autopilot stopped answering"
    REJECTED = "a command was refused by the vehicle; nothing flew"
    ABORTED_BEFORE_ARMING = "stopped before arming; nothing flew"
    PREFLIGHT_FAILED = "a preflight check failed; nothing armed"
    GEOFENCE = "geofence breach: landed from where the vehicle was and disarmed"
    DRY_RUN = "dry run: every check passed; nothing armed"
    NOT_DISARMED = "landed, but the vehicle refused to disarm: disarm it by hand"
    NO_LIFTOFF = "the vehicle never left the floor: landed and disarmed"
    DISARMED_IN_FLIGHT = "the autopilot disarmed the vehicle before the mission ended (its land detector or a failsafe)"
    TAKEN_OVER = "the autopilot left the offboard mode in flight (pilot, ground station or its failsafe); it landed and disarmed"
    CANNOT_FOLLOW = ("the vehicle could not follow: its commands sat at its tilt or thrust limit while the pose "
                     "fell behind (wind, a weak motor); landed from where it was and disarmed")
    POSE_JUMPED = ("the pose source jumped (every pose offset the same way, or the autopilot's estimator reset: "
                   "its frame moved); re-locked on it, landed from where the vehicle was and disarmed")

    @property
    def completed(self) -> bool:
        """Whether the mission was flown to its end."""
        return self is Outcome.COMPLETED


ANOMALY_KINDS: dict[str, str] = {
    "outliers_rejected": "a pose outside the estimator's gate was rejected",
    "stale_poses": "a pose not newer than the last one used (duplicated, reordered or replayed) was ignored",
    "frozen_poses": "a pose exactly repeating the one before (a stuck source) was treated as a dropout",
    "coasting_episodes": "no fresh pose for 1.5 periods: the estimate coasted on its prediction",
    "relocks": "the pose source jumped and the estimator re-locked on it",
    "estimate_resets": "the autopilot's estimate reset farther than the vehicle flies; followed at once (in the air, 0.2 m or more: landed from there)",
    "cannot_follow": "the commands sat at the vehicle's limits while the pose fell behind: the mission was ended",
    "unanswered_commands": "the pose did not answer commands held at the vehicle's limits (a frozen estimate): failsafe",
    "attitude_offset_limit": ("the attitude the autopilot holds sat at the learned offset's limit off the commands "
                              "(is the mocap body frame aligned with the vehicle's?)"),
    "stale_ticks": "a lockstep tick not newer than the last (duplicated or reordered) was echoed but not flown",
    "unexpected_acks": "a COMMAND_ACK answered no pending command (duplicated, or of an older attempt) and was ignored",
    "bad_packets": "the link dropped a packet that failed to decode (bad CRC, truncated)",
    "unknown_packets": "the link ignored a packet of a message outside the dialect",
}
"""The anomalies a flight counts (:attr:`FlightResult.anomalies`), and what each means."""


SAMPLE_COLUMNS = (
    "t_s", "phase", "mission_t_s",
    "x_des_m", "y_des_m", "z_des_m", "x_m", "y_m", "z_m",
    "vx_des_m_s", "vy_des_m_s", "vz_des_m_s", "vx_m_s", "vy_m_s", "vz_m_s",
    "ax_des_m_s2", "ay_des_m_s2", "az_des_m_s2",
    "yaw_des_rad", "yaw_rad",
    "thrust_n", "thrust_norm", "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad",
    "pose_age_s", "flags",
    "roll_rad", "pitch_rad",
)
"""Columns of the samples table, one row per control tick (ENU, SI)."""

FLAG_COASTING = 1
"""The pose was older than 1.5 sample periods: the estimate was predicted."""

FLAG_SATURATED = 2
"""A tilt or thrust clamp changed the controller's output."""

FLAG_FAILSAFE = 4
"""The loop was not closed (failsafe descent)."""


@dataclass(slots=True)
class FlightResult:
    """What one flight produced (filled by the loop; read by the CLI and the run log)."""

    outcome: Outcome = Outcome.ABORTED_BEFORE_ARMING
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, len(SAMPLE_COLUMNS))))
    events: list[tuple[float, str]] = field(default_factory=list)
    trajectory: Trajectory | None = None
    wall_time_s: float = 0.0
    sim_time_s: float = 0.0
    latencies_s: list[float] = field(default_factory=list)
    link_stats: dict[str, int] = field(default_factory=dict)
    anomalies: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ANOMALY_KINDS, 0))
    """How often each of :data:`ANOMALY_KINDS` happened in the flight."""
