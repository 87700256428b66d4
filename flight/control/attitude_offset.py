"""The tilt an autopilot holds against the tilt it was asked for, learned from motion capture.

An offboard controller that sends attitude targets relies on the autopilot to hold them, and the
autopilot holds them on its own attitude estimate.  In a hover an accelerometer bias and a tilt
error look the same to its estimator (both tilt the measured specific force), so how it splits the
two drifts: PX4 SITL's EKF2 (SIH airframe, external vision fused) held roll 1-2 deg off the truth
for seconds at a time, bounded by its accelerometer bias limit (``EKF2_ABL_LIM`` 0.4 m/s^2,
about 2.3 deg).  The vehicle then flies the command plus that offset: ``g`` times 1 deg is
0.17 m/s^2, which the seed's PD law at ``kp`` 6 answers only with 3 cm of position error.  The
loop's learned acceleration bias does not see it: its input is thrust along the *measured* body
axis, which already carries the offset.

Motion capture measures the true attitude.  :class:`AttitudeOffsetObserver` runs the commands
through a first-order model of the autopilot's attitude loop (the vehicle profile's
``attitude_time_constant_s``, on roll and pitch in the heading's frame), takes the measured thrust
axis less the modelled one, and averages it over ``averaging_s``: what is left is the offset the
autopilot adds, in the world frame (a heading change keeps it where it is, as an estimator's tilt
error stays).  The controller cancels it as an acceleration
(:meth:`AttitudeOffsetObserver.acceleration_m_s2`) next to the learned bias.  The offset is
bounded by ``limit_rad``: a larger one is no estimator error but a mocap body frame set up wrong,
and the caller counts it (the anomaly ``attitude_offset_limit``).  A smaller misalignment of the
mocap body frame reads as an offset too, which the observer would cancel although the autopilot
holds its commands; the learned bias, whose input is thrust along the same measured axis, then
learns the opposite and the two cancel.  So a mission asks for this only with
``bias_compensation`` (:mod:`flight.mission` refuses it alone).

It has nothing to learn from an attitude that is the autopilot's own estimate (the pose source
``autopilot``): the autopilot holds its estimate to its command.
"""

from __future__ import annotations

import math

from flight.frames import Quaternion

__all__ = ["AttitudeOffsetObserver"]


class AttitudeOffsetObserver:
    """Learns the world-frame tilt offset between what the autopilot holds and what it was asked.

    Parameters
    ----------
    loop_time_constant_s:
        Time constant of the first-order model of the autopilot's attitude loop, s.
    averaging_s:
        Time constant of the average of the measured-less-modelled thrust axis, s: longer is
        quieter and follows a drifting offset later.
    limit_rad:
        The largest offset learned, rad (the horizontal part of the thrust axis, about the tilt).
    """

    def __init__(self, loop_time_constant_s: float, averaging_s: float = 0.5,
                 limit_rad: float = math.radians(5.0)) -> None:
        if loop_time_constant_s <= 0.0 or averaging_s <= 0.0 or limit_rad <= 0.0:
            raise ValueError("the loop's time constant, the averaging time and the limit must be positive")
        self._tau = loop_time_constant_s
        self._averaging_s = averaging_s
        self._limit = math.sin(limit_rad)
        self._model: tuple[float, float] | None = None
        self._offset = (0.0, 0.0)
        self._at_limit = False
        self._resumed = False  # the next model starts from the measured axis less the offset

    @property
    def offset(self) -> tuple[float, float]:
        """The learned offset: the measured thrust axis less the modelled one, its world x and y
        components (about the tilt offset in rad about world y and -x)."""
        return self._offset

    @property
    def at_limit(self) -> bool:
        """Whether the offset is held at ``limit_rad``."""
        return self._at_limit

    def reset(self) -> None:
        """Forget the model and the offset (the vehicle rests on the floor, or is not flown)."""
        self._model = None
        self._offset = (0.0, 0.0)
        self._at_limit = False
        self._resumed = False

    def restart(self) -> None:
        """Restart the model at the next update, keeping the offset and learning nothing until then
        (after a pose dropout, and through a step that identifies the loop itself)."""
        self._model = None
        self._resumed = True

    def update(self, dt: float, roll_rad: float, pitch_rad: float, yaw_rad: float, measured: Quaternion) -> None:
        """One step: the command just sent (ENU/FLU Z-Y-X Euler angles) and the attitude measured now.

        The model lags roll and pitch as the autopilot's loop does, in the frame of the heading
        (a tilt held through a turn turns with the vehicle), and is compared with the measurement
        as a thrust axis in the world, where the offset is kept."""
        sy, cy = math.sin(yaw_rad), math.cos(yaw_rad)
        w, x, y, z = measured
        nx, ny = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)  # measured thrust axis, world x and y
        ox, oy = self._offset
        model = self._model
        if model is None:
            if self._resumed:
                # Resumed, the loop holds what it held: the measured axis less the offset learned
                # so far (in the heading's frame: u = sin(pitch) cos(roll), v = sin(roll)), not a
                # command it has yet to reach.
                u, v = cy * (nx - ox) + sy * (ny - oy), sy * (nx - ox) - cy * (ny - oy)
                roll = math.asin(max(-1.0, min(1.0, v)))
                pitch = math.asin(max(-1.0, min(1.0, u / max(math.cos(roll), 1e-6))))
                self._model = (roll, pitch)
            else:  # from a reset the loop is taken to hold the command (the offset is yet to be learned)
                self._model = (roll_rad, pitch_rad)
            return
        k = min(dt / self._tau, 1.0)
        roll, pitch = model[0] + k * (roll_rad - model[0]), model[1] + k * (pitch_rad - model[1])
        self._model = (roll, pitch)
        sr, cr, sp = math.sin(roll), math.cos(roll), math.sin(pitch)
        # Body z axis of the modelled attitude (Z-Y-X), world x and y components.
        ex = nx - (cy * sp * cr + sy * sr)
        ey = ny - (sy * sp * cr - cy * sr)
        a = min(dt / self._averaging_s, 1.0)
        ox, oy = ox + a * (ex - ox), oy + a * (ey - oy)
        size = math.hypot(ox, oy)
        self._at_limit = size > self._limit
        if self._at_limit:
            ox, oy = ox * self._limit / size, oy * self._limit / size
        self._offset = (ox, oy)

    def acceleration_m_s2(self, thrust_per_mass_m_s2: float) -> tuple[float, float, float]:
        """The acceleration the offset adds to every command at this thrust, ENU m/s^2."""
        ox, oy = self._offset
        return (thrust_per_mass_m_s2 * ox, thrust_per_mass_m_s2 * oy, 0.0)
