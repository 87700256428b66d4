"""What ArduPilot SITL's sensors see of its physics: a second-order tracker of the state.

SITL's ground contact (``SIM_Aircraft::update_position``, ``GROUND_BEHAVIOR_NO_MOVEMENT``) puts a
copter back on the floor in every physics step in which it is still within a millimetre of it,
and removes only a downward velocity; so a copter lifting off stays on the floor while its climb
rate grows (:mod:`sim_vehicle.physics_kernel`'s lift-off speed).  A state that holds its position
while its velocity grows is not one an IMU and a barometer could measure, so SITL feeds its
sensors, and ``SIM_STATE``, from ``Aircraft::smooth_sensors``: a position and velocity that follow
the physics' with time constant ``tau`` (0.1 s), driven by the physics' acceleration::

    a_s = ((v - v_s) + (p - p_s) / tau) / tau + a
    v_s += a_s dt,   p_s += (mean of v_s over the step) dt

In free flight it settles on the physics state and stays there (the acceleration feeds it
forward).  On the floor with a climb rate ``v`` building, it rises to about ``v tau`` above the
floor: the estimate and the motion capture see the vehicle creep up (12 cm at the 1.2 m/s of
release), and the stack's lift-off detection fires that much before the vehicle leaves.  The
dataflash log of a take-off shows both: ``SIM2.PD`` held at the floor for 0.58 s while ``SIM.Alt``
crept to 0.12 m, then joined it about 0.6 s after the release.
"""

from __future__ import annotations

from flight.frames import Vector3
from sim_vehicle.vehicle_state import RigidBodyState

__all__ = ["SensorSmoothing"]


class SensorSmoothing:
    """The smoothed position and velocity of a state advanced by :meth:`advance` (ENU, SI).

    The correction compares the smoothed state with the physics' at the start of each step (SITL,
    at 1200 Hz, compares it with the end: the same within its step, but not within the emulator's
    10 ms tick), and the velocity is integrated with the trapezoid rule: a smoothing started on the
    state follows any motion of constant acceleration exactly.
    """

    __slots__ = ("_before", "_position", "_tau", "_velocity")

    def __init__(self, time_constant_s: float, state: RigidBodyState) -> None:
        if not time_constant_s > 0.0:
            raise ValueError(f"the smoothing's time constant must be > 0, got {time_constant_s!r}")
        self._tau = time_constant_s
        self._position = list(state.position_m)
        self._velocity = list(state.velocity_m_s)
        self._before: tuple[Vector3, Vector3] = (state.position_m, state.velocity_m_s)

    @property
    def position_m(self) -> Vector3:
        p = self._position
        return (p[0], p[1], p[2])

    @property
    def velocity_m_s(self) -> Vector3:
        v = self._velocity
        return (v[0], v[1], v[2])

    def advance(self, dt_s: float, state: RigidBodyState) -> None:
        """Follow ``state``, ``dt_s`` after the one before (its acceleration: the change of its velocity)."""
        tau = self._tau
        (p0, v0), v1 = self._before, state.velocity_m_s
        ps, vs = self._position, self._velocity
        for i in range(3):
            a = ((v0[i] - vs[i]) + (p0[i] - ps[i]) / tau) / tau + (v1[i] - v0[i]) / dt_s
            start = vs[i]
            vs[i] += a * dt_s
            ps[i] += 0.5 * (start + vs[i]) * dt_s
        self._before = (state.position_m, v1)

    def sensed(self, state: RigidBodyState) -> RigidBodyState:
        """``state`` with the smoothed position and velocity: what the sensors and ``SIM_STATE`` see."""
        return RigidBodyState(self.position_m, self.velocity_m_s, state.attitude, state.angular_velocity_rad_s,
                              state.rotor_thrust_n, state.on_ground)
