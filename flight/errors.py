"""Errors raised by the flight stack.

Expected outcomes (a mission that completed, landed on a failsafe, was
interrupted) are *returned* as :class:`flight.offboard.result.Outcome`; faults are
raised.  The hierarchy::

    FlightError
    ├── ConfigError          (also ValueError)  bad mission / vehicle / world file
    ├── PlanningError        (also ValueError)  no path: start/goal blocked, unreachable
    ├── InfeasibleTrajectory (also ValueError)  beyond thrust, tilt or speed limits
    ├── PreflightError                          a check before arming failed
    └── LinkError                               the MAVLink peer misbehaves
        ├── LinkTimeout      (also TimeoutError) nothing answered in time
        └── CommandRejected                      COMMAND_ACK with a non-accepted result
"""

from __future__ import annotations

from typing import ClassVar

__all__ = [
    "CommandRejected",
    "ConfigError",
    "FlightError",
    "InfeasibleTrajectory",
    "LinkError",
    "LinkTimeout",
    "PlanningError",
    "PreflightError",
]


class FlightError(Exception):
    """Base of every error the flight stack raises on purpose."""


class ConfigError(FlightError, ValueError):
    """A configuration file is wrong.  The message names the file, the field and the fix.

    Parameters
    ----------
    source:
        The file (or other origin, such as ``--vehicle``) the bad value came from.
    field:
        Dotted path of the offending field, e.g. ``trajectory.speed_m_s``.
    problem:
        What is wrong, in words.
    fix:
        What the user should do instead.
    """

    def __init__(self, source: str, field: str, problem: str, fix: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        self.fix = fix
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}. Fix: {fix}")


class PlanningError(FlightError, ValueError):
    """No collision-free path: start or goal out of bounds, blocked, or unreachable."""


class InfeasibleTrajectory(FlightError, ValueError):
    """The trajectory asks for more thrust, tilt or speed than the vehicle has."""


class PreflightError(FlightError):
    """A check before arming failed; nothing was armed."""


class LinkError(FlightError):
    """The MAVLink peer did not behave as an autopilot should."""


class LinkTimeout(LinkError, TimeoutError):
    """Nothing answered within the allowed time."""


class CommandRejected(LinkError):
    """A COMMAND_LONG was answered with a result other than ACCEPTED.

    Attributes
    ----------
    command:
        The MAV_CMD id that was sent.
    result:
        The MAV_RESULT value that came back.
    """

    RESULT_NAMES: ClassVar[dict[int, str]] = {
        0: "ACCEPTED",
        1: "TEMPORARILY_REJECTED",
        2: "DENIED",
        3: "UNSUPPORTED",
        4: "FAILED",
        5: "IN_PROGRESS",
        6: "CANCELLED",
    }

    def __init__(self, command: int, command_name: str, result: int) -> None:
        self.command = command
        self.result = result
        name = self.RESULT_NAMES.get(result, f"result {result}")
        super().__init__(f"{command_name} (MAV_CMD {command}) was refused by the vehicle: {name}")
