"""Position controllers: from a state estimate and a setpoint to an attitude command.

Two controllers share one interface (:class:`Controller`): the seed's
linearized PD law, kept exact for reproducing its tables, and
:class:`GeometricController`, which realises the same commanded acceleration
without the small-angle approximation and adds integral action.

:class:`PDController` is the seed report's law, exactly:

* eq. (2)  ``a_c = a_des + k_d (v_des - v) + k_p (x_des - x)``, per axis;
* eq. (3)  ``F = m (g + a_c,z)`` in newtons (the report's ``/1000g`` converted
  to the KMel's grams; the mapping to normalized thrust is the vehicle
  profile's thrust curve, applied at the MAVLink boundary);
* eq. (7)  ``phi_des = (a_c,x sin(psi) - a_c,y cos(psi)) / g`` and
  ``theta_des = (a_c,x cos(psi) + a_c,y sin(psi)) / g`` with the *measured*
  yaw ``psi``;  the commanded yaw is the setpoint's ``psi_des``.

The small-angle law is kept exact so the seed's numbers can be reproduced; the
only additions are safety clamps (tilt, thrust), reported in the command so
the log shows when they bit.

Both controllers can lead the autopilot's attitude loop (:class:`AttitudeLead`): an autopilot
whose angle loop is slow (PX4's P-only ``MC_ROLL_P`` 4 1/s: 0.25 s) follows a tilt command late,
which costs the position loop its phase; the lead asks for more tilt while the command changes so
that the tilt flown follows the one wanted as a faster loop would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from flight.control.estimation import EstimatedState
from flight.frames import Vector3
from flight.trajectory.piecewise import Setpoint
from flight.vehicle import GRAVITY_M_S2

__all__ = [
    "LEAD_RESPONSE_S",
    "SEED_HARDWARE_GAINS",
    "SEED_SIMULATION_GAINS",
    "AttitudeCommand",
    "AttitudeLead",
    "Controller",
    "Gains",
    "GeometricController",
    "IntegralGains",
    "PDController",
]


@dataclass(frozen=True, slots=True)
class Gains:
    """Per-axis (x, y, z) PD gains of eq. (2): ``kp`` in 1/s^2, ``kd`` in 1/s."""

    kp: Vector3
    kd: Vector3


SEED_HARDWARE_GAINS = Gains(kp=(11.0, 11.0, 11.0), kd=(6.0, 6.0, 6.0))
"""Table III, quadrotor row: the gains the seed flew the real vehicle with."""
SEED_SIMULATION_GAINS = Gains(kp=(22.0, 22.0, 200.0), kd=(10.0, 10.0, 50.0))
"""Table III, simulation row: found too stiff for the real vehicle."""


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """Output of a position controller (ENU world, FLU body).

    Attributes
    ----------
    thrust_n:
        Collective thrust, N (after clamping to [0, max_thrust_n]).
    roll_rad, pitch_rad, yaw_rad:
        Desired attitude, Z-Y-X Euler angles in ENU/FLU, rad.
    saturated:
        Whether a tilt or thrust clamp changed the raw law's output.
    acceleration_m_s2:
        The commanded acceleration ``a_c`` behind it (ENU, before any lead and clamps); the
        offboard loop dead-reckons with it through pose dropouts.
    """

    thrust_n: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    saturated: bool = False
    acceleration_m_s2: Vector3 = field(default=(0.0, 0.0, 0.0), compare=False)


class Controller(Protocol):
    """What the offboard loop needs of a position controller."""

    drag_1_s: Vector3
    """Linear drag per unit mass the controller cancels (1/s per axis; zero: none). The loop's
    estimator expects the same drag of the vehicle, so its bias learns only what is left."""

    def commanded_acceleration(self, state: EstimatedState, reference: Setpoint) -> Vector3:
        """The acceleration the controller asks for now, ENU, m/s^2."""

    def update(self, state: EstimatedState, reference: Setpoint) -> AttitudeCommand:
        """One control step."""


class PDController:
    """The seed's linearized PD position controller, eqs. (2), (3), (7).

    Parameters
    ----------
    gains:
        ``kp`` and ``kd`` per axis.
    mass_kg:
        The mass the controller *believes* (the seed had no scale).
    max_thrust_n:
        Upper thrust clamp, N.
    max_tilt_rad:
        Roll and pitch are each clamped to ``[-max_tilt_rad, max_tilt_rad]``.
    bias_compensation:
        Subtract the estimator's learned acceleration bias
        (:attr:`EstimatedState.bias_m_s2`) from ``a_c``: a disturbance observer
        that cancels what the thrust model misses (the hover thrust an
        autopilot reports wrongly, a payload, drag).  Off: the seed's law exactly.
    drag_1_s:
        Linear drag per unit mass (the profile's ``drag_coefficient_n_s_m`` over
        its mass, 1/s per axis): ``a_c`` adds the acceleration drag takes at the
        reference velocity, ``drag_1_s * v_d``, so that the feed-forward flies
        the trajectory's speed instead of lagging it by ``drag v / kp``.  A
        learned bias is a constant and cannot follow a drag that changes with
        every turn.  Zero: the seed's law exactly.
    attitude_lead_s:
        The autopilot's attitude time constant to lead (:class:`AttitudeLead`):
        roll and pitch come from the led ``a_c`` (the learned bias cancelled after
        the lead, not led), the thrust from ``a_c``.
        Zero: no lead, the seed's law exactly.
    """

    def __init__(self, gains: Gains, *, mass_kg: float, max_thrust_n: float, max_tilt_rad: float,
                 bias_compensation: bool = False, drag_1_s: Vector3 = (0.0, 0.0, 0.0),
                 attitude_lead_s: float = 0.0) -> None:
        if mass_kg <= 0 or max_thrust_n <= 0 or not 0 < max_tilt_rad < math.pi / 2:
            raise ValueError("mass, max thrust must be positive and max tilt in (0, pi/2)")
        self.gains = gains
        self.mass_kg = mass_kg
        self.max_thrust_n = max_thrust_n
        self.max_tilt_rad = max_tilt_rad
        self.bias_compensation = bias_compensation
        self.drag_1_s = drag_1_s
        self.lead = AttitudeLead(attitude_lead_s) if attitude_lead_s else None

    def reset(self) -> None:
        """Forget the lead's history (a new flight)."""
        if self.lead is not None:
            self.lead.reset()

    def commanded_acceleration(self, state: EstimatedState, reference: Setpoint) -> Vector3:
        """Eq. (2): commanded acceleration ``a_c`` in the ENU world, m/s^2 (less the learned bias
        with ``bias_compensation``, plus the drag at the reference velocity with ``drag_1_s``)."""
        kp, kd = self.gains.kp, self.gains.kd
        x, v = state.position_m, state.velocity_m_s
        xd, vd, ad = reference.position_m, reference.velocity_m_s, reference.acceleration_m_s2
        b = state.bias_m_s2 if self.bias_compensation else (0.0, 0.0, 0.0)
        d = self.drag_1_s
        return (
            ad[0] + kd[0] * (vd[0] - v[0]) + kp[0] * (xd[0] - x[0]) - b[0] + d[0] * vd[0],
            ad[1] + kd[1] * (vd[1] - v[1]) + kp[1] * (xd[1] - x[1]) - b[1] + d[1] * vd[1],
            ad[2] + kd[2] * (vd[2] - v[2]) + kp[2] * (xd[2] - x[2]) - b[2] + d[2] * vd[2],
        )

    def update(self, state: EstimatedState, reference: Setpoint) -> AttitudeCommand:
        """One control step: eqs. (2), (3) and (7), then the safety clamps."""
        g = GRAVITY_M_S2
        acx, acy, acz = self.commanded_acceleration(state, reference)
        tx, ty = (acx, acy) if self.lead is None else _led(self.lead, state, acx, acy, self.bias_compensation)
        psi = state.yaw_rad
        s, c = math.sin(psi), math.cos(psi)
        thrust = self.mass_kg * (g + acz)
        roll = (tx * s - ty * c) / g
        pitch = (tx * c + ty * s) / g
        lim = self.max_tilt_rad
        clamped_roll = min(max(roll, -lim), lim)
        clamped_pitch = min(max(pitch, -lim), lim)
        clamped_thrust = min(max(thrust, 0.0), self.max_thrust_n)
        saturated = clamped_roll != roll or clamped_pitch != pitch or clamped_thrust != thrust
        return AttitudeCommand(clamped_thrust, clamped_roll, clamped_pitch, reference.yaw_rad, saturated, (acx, acy, acz))


LEAD_RESPONSE_S = 0.05
"""Time constant the attitude lead gives the autopilot's attitude loop, s: five control ticks.
Faster multiplies the noise of the commanded acceleration by more (``tau / alpha`` at high
frequency): on the emulator's PX4 SIH model the slow helix's x error was 1.93 / 2.03 / 2.18 /
2.27 cm at 0.03 / 0.05 / 0.08 / 0.10 s, the roll commands' standard deviation 5.5 / 5.4 / 5.0 /
4.7 deg (without the lead 3.1 cm and 3.7 deg)."""

# Above this gap between two control steps (a stall, a first step after a pause) the lead starts
# afresh rather than read a step of the command into its derivative.
_LEAD_MAX_GAP_S = 0.1


class AttitudeLead:
    """Lead compensation of an autopilot's attitude loop, on the horizontal commanded acceleration.

    An attitude loop of time constant ``tau`` turns a tilt command into the tilt flown as
    ``1 / (1 + tau s)``.  The lead passes the commanded acceleration through
    ``(1 + tau s) / (1 + alpha s)`` first, so that the tilt flown follows the command wanted as
    ``1 / (1 + alpha s)``: a loop ``alpha`` fast.  Written as ``y = a + (tau / alpha - 1)(a - l)``
    with ``l`` the command low-passed at ``alpha`` (exactly discretized for any step), it is the
    command itself in a steady state and ``tau / alpha`` times a step at the step.

    Parameters
    ----------
    loop_time_constant_s:
        ``tau``, the autopilot's attitude time constant (the vehicle profile's).
    response_s:
        ``alpha``, the time constant asked of the loop; less than ``tau``.
    """

    __slots__ = ("_base", "_base_s", "_gain", "_step_low", "_step_s", "loop_time_constant_s", "response_s")

    def __init__(self, loop_time_constant_s: float, response_s: float = LEAD_RESPONSE_S) -> None:
        if not (math.isfinite(loop_time_constant_s) and 0.0 < response_s < loop_time_constant_s):
            raise ValueError(f"the attitude lead needs 0 < response ({response_s} s) < the loop's time constant "
                             f"({loop_time_constant_s} s)")
        self.loop_time_constant_s = loop_time_constant_s
        self.response_s = response_s
        self._gain = loop_time_constant_s / response_s - 1.0
        # The low-pass at the last step (of its last command) and, once a step followed, at the step
        # before it: a second call in one step leads from the same history as the first.
        self._step_low: tuple[float, float] | None = None
        self._step_s = 0.0
        self._base: tuple[float, float] | None = None
        self._base_s = 0.0

    def reset(self) -> None:
        """Forget the command's history (the next step starts afresh)."""
        self._step_low = self._base = None

    def apply(self, time_s: float, ax: float, ay: float) -> tuple[float, float]:
        """The led horizontal acceleration for the command ``(ax, ay)`` at ``time_s``, ENU, m/s^2.

        A second call at the same time leads its own command from the history before that time
        (the offboard loop asks again when a tick changes the phase).
        """
        if self._step_low is None or not 0.0 <= time_s - self._step_s <= _LEAD_MAX_GAP_S:
            self._step_low, self._step_s, self._base = (ax, ay), time_s, None
            return ax, ay
        if time_s > self._step_s:  # a new step: the last one's low-pass is the history
            self._base, self._base_s, self._step_s = self._step_low, self._step_s, time_s
        base = self._base
        if base is None:  # asked again in the first step: nothing to lead from yet
            self._step_low = (ax, ay)
            return ax, ay
        k = -math.expm1(-(time_s - self._base_s) / self.response_s)
        lx, ly = base[0] + k * (ax - base[0]), base[1] + k * (ay - base[1])
        self._step_low = (lx, ly)
        g = self._gain
        return ax + g * (ax - lx), ay + g * (ay - ly)


@dataclass(frozen=True, slots=True)
class IntegralGains:
    """Per-axis integral gain ``ki`` (1/s^3) and the largest acceleration (m/s^2) the integral may add."""

    ki: Vector3 = (0.0, 0.0, 4.0)
    limit_m_s2: float = 2.0


class GeometricController:
    """A nonlinear (geometric) position controller with integral action.

    Improves on the seed's two admitted weaknesses:

    * *the linearized law on sharp turns*: the commanded acceleration ``a_c`` of
      eq. (2) (plus the integral) is realised exactly, not to first order: the
      thrust vector is ``f = m (a_c + g e_z)``, the desired body z axis is
      ``f / |f|``, the heading comes from the yaw setpoint (Lee, Leok and
      McClamroch 2010; Mellinger and Kumar 2011; PX4's ``bodyzToAttitude``
      construction, which keeps the Z-Y-X yaw equal to the setpoint), and the
      thrust magnitude is
      ``f`` projected on the vehicle's *measured* body z axis, so no thrust is
      wasted while the attitude loop catches up;
    * *the unknown mass and the steady-state z error*: an integral of the
      position error (clamped, anti-windup) absorbs a wrong believed mass,
      which the seed blamed for its z errors.

    Tilt is limited by shrinking the horizontal part of ``f``, keeping the
    vertical part (altitude has priority over position, as in PX4).
    ``bias_compensation``, ``drag_1_s`` and ``attitude_lead_s`` work as in
    :class:`PDController` (the led ``a_c`` makes the horizontal part of ``f``,
    from which both the attitude and the thrust come).
    """

    def __init__(self, gains: Gains, *, mass_kg: float, max_thrust_n: float, max_tilt_rad: float,
                 integral: IntegralGains | None = None, bias_compensation: bool = False,
                 drag_1_s: Vector3 = (0.0, 0.0, 0.0), attitude_lead_s: float = 0.0) -> None:
        if mass_kg <= 0 or max_thrust_n <= 0 or not 0 < max_tilt_rad < math.pi / 2:
            raise ValueError("mass, max thrust must be positive and max tilt in (0, pi/2)")
        self.gains = gains
        self.bias_compensation = bias_compensation
        self.drag_1_s = drag_1_s
        self.integral_gains = integral or IntegralGains()
        self.mass_kg = mass_kg
        self.max_thrust_n = max_thrust_n
        self.max_tilt_rad = max_tilt_rad
        self._integral = [0.0, 0.0, 0.0]
        self._last_time_s: float | None = None
        self.lead = AttitudeLead(attitude_lead_s) if attitude_lead_s else None

    def reset(self) -> None:
        """Forget the integral and the lead's history (a new flight)."""
        self._integral = [0.0, 0.0, 0.0]
        self._last_time_s = None
        if self.lead is not None:
            self.lead.reset()

    @property
    def integral_m_s2(self) -> Vector3:
        """The acceleration the integral currently adds, m/s^2 (ENU)."""
        ki = self.integral_gains.ki
        i = self._integral
        return (ki[0] * i[0], ki[1] * i[1], ki[2] * i[2])

    def commanded_acceleration(self, state: EstimatedState, reference: Setpoint) -> Vector3:
        """Eq. (2) plus the integral term, ENU, m/s^2 (does not advance the integral)."""
        kp, kd = self.gains.kp, self.gains.kd
        x, v = state.position_m, state.velocity_m_s
        xd, vd, ad = reference.position_m, reference.velocity_m_s, reference.acceleration_m_s2
        ia = self.integral_m_s2
        b = state.bias_m_s2 if self.bias_compensation else (0.0, 0.0, 0.0)
        d = self.drag_1_s
        return (
            ad[0] + kd[0] * (vd[0] - v[0]) + kp[0] * (xd[0] - x[0]) + ia[0] - b[0] + d[0] * vd[0],
            ad[1] + kd[1] * (vd[1] - v[1]) + kp[1] * (xd[1] - x[1]) + ia[1] - b[1] + d[1] * vd[1],
            ad[2] + kd[2] * (vd[2] - v[2]) + kp[2] * (xd[2] - x[2]) + ia[2] - b[2] + d[2] * vd[2],
        )

    def _advance_integral(self, state: EstimatedState, reference: Setpoint) -> None:
        t = state.time_s
        last, self._last_time_s = self._last_time_s, t
        if last is None or not 0.0 < t - last < 0.1:
            return  # first tick, or a gap: integrate nothing across it
        dt = t - last
        ki, limit = self.integral_gains.ki, self.integral_gains.limit_m_s2
        for axis in range(3):
            if ki[axis] <= 0.0:
                continue
            error = reference.position_m[axis] - state.position_m[axis]
            bound = limit / ki[axis]
            self._integral[axis] = min(max(self._integral[axis] + error * dt, -bound), bound)

    def update(self, state: EstimatedState, reference: Setpoint) -> AttitudeCommand:
        """One control step; advances the integral by the time since the last call."""
        self._advance_integral(state, reference)
        g, m = GRAVITY_M_S2, self.mass_kg
        acx, acy, acz = self.commanded_acceleration(state, reference)
        fz = m * (g + acz)
        saturated = False
        if fz < 0.05 * m * g:
            fz, saturated = 0.05 * m * g, True  # never ask to be pulled down: keep the axis defined
        tx, ty = (acx, acy) if self.lead is None else _led(self.lead, state, acx, acy, self.bias_compensation)
        fx, fy = m * tx, m * ty
        horizontal = math.hypot(fx, fy)
        max_horizontal = fz * math.tan(self.max_tilt_rad)
        if horizontal > max_horizontal:
            scale = max_horizontal / horizontal
            fx, fy, saturated = fx * scale, fy * scale, True
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3 = (fx / norm, fy / norm, fz / norm)
        psi = reference.yaw_rad
        # PX4's bodyzToAttitude: body x is perpendicular to the heading's y axis,
        # so the Z-Y-X yaw of the result is exactly the setpoint's yaw.
        y_c = (-math.sin(psi), math.cos(psi), 0.0)
        b1 = _normalized(_cross(y_c, b3))
        b2 = _cross(b3, b1)
        # Z-Y-X Euler angles of R = [b1 b2 b3] (columns).
        pitch = math.asin(max(-1.0, min(1.0, -b1[2])))
        roll = math.atan2(b2[2], b3[2])
        yaw = math.atan2(b1[1], b1[0])
        # Thrust along the body z axis the vehicle actually has now.
        z_body = _body_z(state)
        thrust = fx * z_body[0] + fy * z_body[1] + fz * z_body[2]
        clamped = min(max(thrust, 0.0), self.max_thrust_n)
        return AttitudeCommand(clamped, roll, pitch, yaw, saturated or clamped != thrust, (acx, acy, acz))


def _led(lead: AttitudeLead, state: EstimatedState, ax: float, ay: float, bias_compensation: bool) -> tuple[float, float]:
    """The horizontal ``a_c`` through ``lead``, the learned bias cancelled after it, not led.

    The bias is the estimator's reading of what the commands miss, not a command: led, a bias
    learning fast from PX4's estimate (a random walk of 5 m/s^2 per sqrt(s)) drove the
    firmware's roll commands into the 35 deg clamps at 1.2 Hz (sd 13 deg); cancelled after the
    lead, the slow helix flew with roll commands of sd 7.8 deg (7.7-8.4 at the profile's 8)."""
    if not bias_compensation:
        return lead.apply(state.time_s, ax, ay)
    bx, by = state.bias_m_s2[0], state.bias_m_s2[1]
    tx, ty = lead.apply(state.time_s, ax + bx, ay + by)
    return tx - bx, ty - by


def _cross(a: Vector3, b: Vector3) -> Vector3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _normalized(v: Vector3) -> Vector3:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


def _body_z(state: EstimatedState) -> Vector3:
    w, x, y, z = state.attitude
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
