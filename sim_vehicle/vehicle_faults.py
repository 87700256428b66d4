"""Faults of the emulated airframe: a payload attached in flight, gusts, one weak motor.

:class:`VehicleFaults` is the schedule (simulated seconds from the emulator's start);
:class:`FaultSchedule` steps a :class:`~sim_vehicle.dynamics.Quadrotor` through it,
splitting a tick's physics steps where a payload is attached or a gust starts or
ends, so each takes effect at the physics step of its instant (the first step whose
start is at or after it), not at the next tick.  Nothing here is random.

A payload adds mass at the centre of mass (weight and, in proportion, inertia: see
:class:`~sim_vehicle.dynamics.Quadrotor`); a gust is a force at the centre of mass,
world ENU, N, over a half-open window ``[start, start + duration)``; a weak motor
gives a fixed share of the thrust it is asked for, throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.frames import Vector3
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

__all__ = ["FaultSchedule", "VehicleFaultCounts", "VehicleFaults"]


@dataclass(frozen=True, slots=True)
class VehicleFaults:
    """The airframe's faults.

    Attributes
    ----------
    payloads:
        ``(time_s, mass_kg)``: that much mass attached from ``time_s`` on (they add up).
    gusts:
        ``(start_s, duration_s, fx_n, fy_n, fz_n)``: a force (N, world ENU) over
        ``[start_s, start_s + duration_s)``; overlapping gusts add up.
    weak_motor:
        ``(index, scale)``: rotor ``index`` (0-3, the order of :mod:`sim_vehicle.motors`)
        gives ``scale`` in ``(0, 1]`` of its commanded thrust; ``None``: all healthy.

    Raises
    ------
    ValueError
        A value is out of range or not finite; the message names the field.
    """

    payloads: tuple[tuple[float, float], ...] = ()
    gusts: tuple[tuple[float, float, float, float, float], ...] = ()
    weak_motor: tuple[int, float] | None = None

    def __post_init__(self) -> None:
        for i, payload in enumerate(self.payloads):
            if len(payload) != 2 or not all(math.isfinite(v) for v in payload):
                raise ValueError(f"payloads[{i}] must be two finite numbers (time_s, mass_kg), got {payload!r}")
            if payload[0] < 0 or not payload[1] > 0:
                raise ValueError(f"payloads[{i}] needs time_s >= 0 and mass_kg > 0, got {payload!r}")
        for i, gust in enumerate(self.gusts):
            if len(gust) != 5 or not all(math.isfinite(v) for v in gust):
                raise ValueError(
                    f"gusts[{i}] must be five finite numbers (start_s, duration_s, fx, fy, fz), got {gust!r}"
                )
            if gust[0] < 0 or not gust[1] > 0:
                raise ValueError(f"gusts[{i}] needs start_s >= 0 and duration_s > 0, got {gust!r}")
        if self.weak_motor is not None:
            index, scale = self.weak_motor
            if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= 3:
                raise ValueError(f"weak_motor index must be 0, 1, 2 or 3, got {index!r}")
            if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
                raise ValueError(f"weak_motor scale must be in (0, 1], got {scale!r}")

    @property
    def motor_scale(self) -> tuple[float, float, float, float]:
        """Each rotor's share of its commanded thrust."""
        scale = [1.0, 1.0, 1.0, 1.0]
        if self.weak_motor is not None:
            scale[self.weak_motor[0]] = float(self.weak_motor[1])
        return (scale[0], scale[1], scale[2], scale[3])

    @property
    def scheduled(self) -> bool:
        """Whether anything changes in flight (a payload or a gust)."""
        return bool(self.payloads or self.gusts)


@dataclass(slots=True)
class VehicleFaultCounts:
    """What the airframe's faults did so far (mutable, owned by the schedule)."""

    payloads_attached: int = 0
    """Payloads attached."""
    gust_steps: int = 0
    """Physics steps with a gust force acting."""


class FaultSchedule:
    """Steps a quadrotor through a :class:`VehicleFaults` schedule.

    Parameters
    ----------
    faults:
        The schedule, simulated seconds from the start.
    quad:
        The airframe to step (built with ``motor_scale=faults.motor_scale``).
    """

    __slots__ = ("_changes", "_quad", "counts", "faults")

    def __init__(self, faults: VehicleFaults, quad: Quadrotor) -> None:
        self.faults = faults
        self._quad = quad
        rate = quad.physics_rate_hz
        # Physics steps at which the load changes: an instant takes effect at the first
        # step starting at or after it (a small tolerance for float instants on the grid).
        edges = {math.ceil(t * rate - 1e-6) for t, _ in faults.payloads}
        for start, duration, *_ in faults.gusts:
            edges.add(math.ceil(start * rate - 1e-6))
            edges.add(math.ceil((start + duration) * rate - 1e-6))
        self._changes = tuple(sorted(edges))
        self.counts = VehicleFaultCounts()
        """What each fault did so far."""

    def load_at(self, step: int) -> tuple[float, Vector3]:
        """Payload (kg) and external force (N, ENU) acting during physics step ``step``."""
        rate = self._quad.physics_rate_hz
        payload = sum(kg for t, kg in self.faults.payloads if step >= math.ceil(t * rate - 1e-6))
        fx = fy = fz = 0.0
        for start, duration, gx, gy, gz in self.faults.gusts:
            if math.ceil(start * rate - 1e-6) <= step < math.ceil((start + duration) * rate - 1e-6):
                fx, fy, fz = fx + gx, fy + gy, fz + gz
        return payload, (fx, fy, fz)

    def advance(
        self, state: RigidBodyState, setpoint: AttitudeSetpoint | None, first_step: int, steps: int
    ) -> RigidBodyState:
        """The state after physics steps ``first_step .. first_step + steps - 1`` under the schedule."""
        quad, counts = self._quad, self.counts
        step, end = first_step, first_step + steps
        while step < end:
            stop = next((c for c in self._changes if c > step), end)
            stop = min(stop, end)
            payload, force = self.load_at(step)
            if force != (0.0, 0.0, 0.0):
                counts.gust_steps += stop - step
            state = quad.advance_steps(state, setpoint, stop - step, payload_kg=payload, force_n=force)
            step = stop
        rate = quad.physics_rate_hz
        counts.payloads_attached = sum(1 for t, _ in self.faults.payloads if end > math.ceil(t * rate - 1e-6))
        return state
