"""Motion-capture model: what a Vicon/OptiTrack system reports about the emulated vehicle.

Samples are taken on the exact grid ``k / rate_hz`` (frame ``k``), each from the
state the emulator passes to :meth:`MocapModel.capture` at or just after that
instant, with white position noise, a small random attitude error, a fixed
latency before they can be delivered, and dropouts: scheduled windows (the seed
lost Vicon at 28 s and 43 s) and random bursts.

Everything random is drawn from the injected ``numpy.random.Generator``, in a fixed
order per frame, so the same seed and the same sequence of calls give identical
samples.  World frame ENU, body FLU, SI units, quaternions ``(w, x, y, z)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flight.frames import Quaternion, Vector3

if TYPE_CHECKING:
    from sim_vehicle.dynamics import RigidBodyState

__all__ = ["MAX_RATE_HZ", "MIN_RATE_HZ", "MocapConfig", "MocapModel", "PoseSample"]

MIN_RATE_HZ = 1.0
"""Slowest mocap rate accepted, Hz."""
MAX_RATE_HZ = 500.0
"""Fastest mocap rate accepted, Hz."""

# Grid instants closer than this to a query time count as reached: simulated time is
# usually a sum of float steps and lands a few ulps either side of k / rate.
_TIME_TOLERANCE_S = 1e-9
# Normals per block of pre-drawn noise (a multiple of the six each frame uses).
_NOISE_BLOCK = 6 * 256


@dataclass(frozen=True, slots=True)
class MocapConfig:
    """Motion-capture settings.

    Attributes
    ----------
    rate_hz:
        Frame rate, Hz, in ``[1, 500]``.
    position_noise_m:
        Standard deviation of the white position noise per world axis, m.
    attitude_noise_rad:
        Standard deviation per body axis of the rotation vector of a small random
        rotation applied to the true attitude, rad.
    latency_s:
        Delay from a frame's capture to its delivery, s.
    dropout_probability:
        Chance, per frame not already lost, that a random dropout burst starts there.
    dropout_mean_s:
        Mean length of a random burst (exponentially distributed), s.
    scheduled_dropouts:
        Windows ``(start_s, duration_s)`` in which no frame is captured, half-open
        ``[start, start + duration)``.

    Raises
    ------
    ValueError
        A value is out of range or not finite; the message names the field.
    """

    rate_hz: float = 100.0
    position_noise_m: float = 0.002
    attitude_noise_rad: float = 0.002
    latency_s: float = 0.010
    dropout_probability: float = 0.0
    dropout_mean_s: float = 0.1
    scheduled_dropouts: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("rate_hz", "position_noise_m", "attitude_noise_rad", "latency_s",
                     "dropout_probability", "dropout_mean_s"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"mocap {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"mocap {name} must be finite, got {value!r}")
        if not MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(
                f"mocap rate_hz must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, "
                f"got {self.rate_hz}"
            )
        for name in ("position_noise_m", "attitude_noise_rad", "latency_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"mocap {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_probability <= 1.0:
            raise ValueError(
                f"mocap dropout_probability must be in [0, 1], got {self.dropout_probability}"
            )
        if not self.dropout_mean_s > 0:
            raise ValueError(f"mocap dropout_mean_s must be > 0, got {self.dropout_mean_s}")
        for i, window in enumerate(self.scheduled_dropouts):
            if len(window) != 2:
                raise ValueError(
                    f"mocap scheduled_dropouts[{i}] must be (start_s, duration_s), got {window!r}"
                )
            start, duration = window
            if not (math.isfinite(start) and math.isfinite(duration)):
                raise ValueError(f"mocap scheduled_dropouts[{i}] must be finite, got {window!r}")
            if start < 0 or duration < 0:
                raise ValueError(
                    f"mocap scheduled_dropouts[{i}] start and duration must be >= 0, got {window!r}"
                )

    @property
    def period_s(self) -> float:
        """Frame period, s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One motion-capture frame.

    Attributes
    ----------
    capture_time_s:
        Simulated time the frame was captured, ``sequence / rate_hz``, s.
    position_m:
        Measured position, world ENU, m.
    attitude:
        Measured attitude, body FLU -> world ENU, unit quaternion ``(w, x, y, z)``, ``w >= 0``.
    sequence:
        Frame number ``k`` on the capture grid; a gap means frames were lost.
    """

    capture_time_s: float
    position_m: Vector3
    attitude: Quaternion
    sequence: int


class MocapModel:
    """Samples the vehicle's pose on a fixed grid and delivers it after a latency.

    The emulator calls :meth:`capture` after every physics advance with the current
    simulated time and state, and :meth:`due` whenever it can send; a frame due at
    ``k / rate_hz`` is taken at the first ``capture`` at or after that instant, so an
    emulator that wants frames exactly on the grid advances to
    :meth:`next_capture_time_s`.  When a single ``capture`` call has passed several
    grid instants, only the latest is taken (the earlier ones would all show the
    same pose) and the others are lost, visible as a gap in ``sequence``.

    Parameters
    ----------
    config:
        Rate, noise, latency and dropouts.
    rng:
        The only source of randomness; same seed, same samples.
    """

    __slots__ = ("_burst_end_s", "_next_frame", "_noise", "_noise_at", "_queue", "_rng", "config")

    def __init__(self, config: MocapConfig, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.config = config
        self._rng = rng
        self._next_frame = 0
        self._burst_end_s = -math.inf
        self._queue: deque[PoseSample] = deque()
        # Standard normals drawn a block at a time (one draw per frame costs more than the
        # rest of the frame); consumed six per frame in order, so still one seed -> one run.
        self._noise: list[float] = []
        self._noise_at = 0

    def next_capture_time_s(self) -> float:
        """Grid instant of the next frame not yet taken or skipped, s."""
        return self._next_frame / self.config.rate_hz

    def capture(self, time_s: float, state: RigidBodyState) -> None:
        """Take the frame due at or before ``time_s`` (s, simulated) from ``state``, if any.

        Nothing happens if no grid instant has been reached since the last frame.
        A frame inside a dropout is not taken (and advances the grid all the same).
        """
        cfg = self.config
        frame = math.floor((time_s + _TIME_TOLERANCE_S) * cfg.rate_hz)
        if frame < self._next_frame:
            return
        self._next_frame = frame + 1
        capture_time_s = frame / cfg.rate_hz
        if self._dropped(capture_time_s):
            return
        i = self._noise_at
        if i + 6 > len(self._noise):
            self._noise = self._rng.standard_normal(_NOISE_BLOCK).tolist()
            i = 0
        n = self._noise
        self._noise_at = i + 6
        sp = cfg.position_noise_m
        sa = cfg.attitude_noise_rad
        x, y, z = state.position_m
        position = (x + sp * n[i], y + sp * n[i + 1], z + sp * n[i + 2])
        attitude = _perturb(state.attitude, sa * n[i + 3], sa * n[i + 4], sa * n[i + 5])
        self._queue.append(PoseSample(capture_time_s, position, attitude, frame))

    def due(self, time_s: float) -> list[PoseSample]:
        """Frames with ``capture_time_s + latency_s <= time_s`` (s), oldest first.

        They are removed from the queue: each frame is delivered once.
        """
        limit = time_s - self.config.latency_s + _TIME_TOLERANCE_S
        out: list[PoseSample] = []
        queue = self._queue
        while queue and queue[0].capture_time_s <= limit:
            out.append(queue.popleft())
        return out

    def _dropped(self, capture_time_s: float) -> bool:
        for start, duration in self.config.scheduled_dropouts:
            if start - _TIME_TOLERANCE_S <= capture_time_s < start + duration - _TIME_TOLERANCE_S:
                return True
        if capture_time_s < self._burst_end_s - _TIME_TOLERANCE_S:
            return True
        p = self.config.dropout_probability
        if p > 0.0 and self._rng.random() < p:
            self._burst_end_s = capture_time_s + self._rng.exponential(self.config.dropout_mean_s)
            return True
        return False


def _perturb(q: Quaternion, rx: float, ry: float, rz: float) -> Quaternion:
    """``q * exp(r / 2)``: ``q`` turned by the small body-frame rotation vector ``r`` (rad),
    unit, ``w >= 0``."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle > 0.0:
        s = math.sin(0.5 * angle) / angle
        dw, dx, dy, dz = math.cos(0.5 * angle), rx * s, ry * s, rz * s
    else:
        dw, dx, dy, dz = 1.0, 0.0, 0.0, 0.0
    w, x, y, z = q
    pw = w * dw - x * dx - y * dy - z * dz
    px = w * dx + x * dw + y * dz - z * dy
    py = w * dy - x * dz + y * dw + z * dx
    pz = w * dz + x * dy - y * dx + z * dw
    n = math.sqrt(pw * pw + px * px + py * py + pz * pz)
    if pw < 0.0:
        n = -n
    return (pw / n, px / n, py / n, pz / n)
