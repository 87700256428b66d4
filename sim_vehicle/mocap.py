"""Motion-capture model: what a Vicon/OptiTrack system reports about the emulated vehicle.

Samples are taken on the exact grid ``k / rate_hz`` (frame ``k``), each from the
state the emulator passes to :meth:`MocapModel.capture` at or just after that
instant, with white position noise, a small random attitude error, a fixed
latency before they can be delivered, and dropouts: scheduled windows (the seed
lost Vicon at 28 s and 43 s) and random bursts.

Faults a real tracker shows, all off by default (:class:`MocapConfig`): outliers (a
frame's position thrown a fixed distance in a random direction), jumps (from an
instant on, every frame offset by a fixed vector: a re-calibrated or swapped body),
freezes (a stuck tracker: the last reported pose repeated, fresh stamps), latency
steps (the delivery delay changes at an instant; delivery stays first in, first out)
and rate steps (the frame rate drops at an instant, never above the base rate, which
is the emulator's tick).  Each is counted in :attr:`MocapModel.counts`.

Everything random is drawn from the injected ``numpy.random.Generator``, in a fixed
order per frame (dropout, noise, outlier), so the same seed and the same sequence of
calls give identical samples, and a fault not asked for draws nothing: with none
asked the samples are those of the model without faults.  World frame ENU, body FLU,
SI units, quaternions ``(w, x, y, z)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flight.frames import Quaternion, Vector3

if TYPE_CHECKING:
    from sim_vehicle.vehicle_state import RigidBodyState

__all__ = ["MAX_RATE_HZ", "MIN_RATE_HZ", "MocapConfig", "MocapFaultCounts", "MocapModel", "PoseSample"]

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
    outlier_probability, outlier_size_m:
        Chance per captured frame that its position is thrown ``outlier_size_m`` (m)
        away from the noisy one in a uniformly random direction.
    jumps:
        ``(time_s, dx_m, dy_m, dz_m)``: every frame captured at or after ``time_s``
        is offset by that vector (world ENU, m); jumps add up.
    freezes:
        Windows ``(start_s, duration_s)`` in which the tracker is stuck: every frame
        repeats the last reported position and attitude exactly, with its own stamp.
    latency_steps:
        ``(time_s, latency_s)``: frames captured at or after ``time_s`` wait that
        long (the latest step reached wins).
    rate_steps:
        ``(time_s, rate_hz)``: from ``time_s`` frames come at ``rate_hz`` (at most
        ``rate_hz`` of the config, the tick rate): a frame is taken on the first
        tick at or after each instant ``time_s + j / rate_hz`` and stamped with the
        tick's time.
    body_offset_rad:
        The markers' frame set off the vehicle's axes: every reported attitude is the true one
        turned by this body-frame rotation vector (roll, pitch, yaw; rad).  The position is the
        vehicle's.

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
    outlier_probability: float = 0.0
    outlier_size_m: float = 0.0
    jumps: tuple[tuple[float, float, float, float], ...] = ()
    freezes: tuple[tuple[float, float], ...] = ()
    latency_steps: tuple[tuple[float, float], ...] = ()
    rate_steps: tuple[tuple[float, float], ...] = ()
    body_offset_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "position_noise_m", "attitude_noise_rad", "latency_s",
                     "dropout_probability", "dropout_mean_s", "outlier_probability",
                     "outlier_size_m"):  # fmt: skip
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
        if len(self.body_offset_rad) != 3 or not all(math.isfinite(a) and abs(a) <= 0.5 for a in self.body_offset_rad):
            raise ValueError(f"mocap body_offset_rad must be three angles within 0.5 rad, got {self.body_offset_rad}")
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
        if not 0.0 <= self.outlier_probability <= 1.0:
            raise ValueError(
                f"mocap outlier_probability must be in [0, 1], got {self.outlier_probability}"
            )
        if self.outlier_size_m < 0:
            raise ValueError(f"mocap outlier_size_m must be >= 0, got {self.outlier_size_m}")
        _check_schedule("jumps", self.jumps, 4, "(time_s, dx_m, dy_m, dz_m)", None)
        _check_schedule("freezes", self.freezes, 2, "(start_s, duration_s)", (0.0, math.inf))
        _check_schedule("latency_steps", self.latency_steps, 2, "(time_s, latency_s)", (0.0, math.inf))
        _check_schedule("rate_steps", self.rate_steps, 2, "(time_s, rate_hz)", (MIN_RATE_HZ, self.rate_hz))

    @property
    def has_faults(self) -> bool:
        """Whether any fault beyond noise, latency and dropouts is asked for."""
        return bool(self.outlier_probability > 0.0 or self.jumps or self.freezes
                    or self.latency_steps or self.rate_steps)  # fmt: skip

    @property
    def period_s(self) -> float:
        """Frame period, s."""
        return 1.0 / self.rate_hz


def _check_schedule(
    name: str,
    items: tuple[tuple[float, ...], ...],
    size: int,
    shape: str,
    value_range: tuple[float, float] | None,
) -> None:
    """Each item of a fault schedule has ``size`` finite numbers, a time >= 0, and its
    second number within ``value_range`` (inclusive; ``None``: any)."""
    for i, item in enumerate(items):
        if len(item) != size:
            raise ValueError(f"mocap {name}[{i}] must be {shape}, got {item!r}")
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in item):
            raise ValueError(f"mocap {name}[{i}] must be finite numbers {shape}, got {item!r}")
        if item[0] < 0:
            raise ValueError(f"mocap {name}[{i}] time must be >= 0 s, got {item!r}")
        if value_range is not None and not value_range[0] <= item[1] <= value_range[1]:
            raise ValueError(
                f"mocap {name}[{i}] second value must be in [{value_range[0]:g}, {value_range[1]:g}], "
                f"got {item!r}"
            )


@dataclass(slots=True)
class MocapFaultCounts:
    """Frames each mocap fault touched (mutable, owned by the model)."""

    scheduled_dropped: int = 0
    """Frames lost in a scheduled dropout window."""
    random_dropped: int = 0
    """Frames lost in a random dropout burst."""
    outliers: int = 0
    """Frames with an outlier position."""
    jumped: int = 0
    """Frames offset by a jump."""
    frozen: int = 0
    """Frames repeating the last reported pose."""
    latency_stepped: int = 0
    """Frames delivered with a stepped latency."""
    rate_skipped: int = 0
    """Ticks with no frame because a rate step lowered the rate."""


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

    __slots__ = ("_body_offset", "_burst_end_s", "_faults", "_last", "_next_frame", "_noise", "_noise_at", "_queue",
                 "_rate_slot", "_rng", "config", "counts")  # fmt: skip

    def __init__(self, config: MocapConfig, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.config = config
        self._rng = rng
        self._next_frame = 0
        self._burst_end_s = -math.inf
        # (latency_s, frame) in capture order: delivery is first in, first out.
        self._queue: deque[tuple[float, PoseSample]] = deque()
        self._faults = config.has_faults
        self._last: PoseSample | None = None
        self._rate_slot = (-1, -1)  # (rate step index, slot j) of the last frame taken under a step
        self.counts = MocapFaultCounts()
        """What each fault did so far (frames touched)."""
        # Standard normals drawn a block at a time (one draw per frame costs more than the
        # rest of the frame); consumed six per frame in order, so still one seed -> one run.
        self._noise: list[float] = []
        self._noise_at = 0
        # The markers' body-frame offset, None when there is none (checked once, not per frame).
        self._body_offset = config.body_offset_rad if any(config.body_offset_rad) else None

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
        if self._faults and self._rate_skips(capture_time_s):
            return
        if self._dropped(capture_time_s):
            return
        if self._faults:
            self._capture_faulty(capture_time_s, frame, state)
            return
        position, attitude = self._noisy(state)
        self._queue.append((cfg.latency_s, PoseSample(capture_time_s, position, attitude, frame)))

    def _noisy(self, state: RigidBodyState) -> tuple[Vector3, Quaternion]:
        """The state's pose with this frame's noise (six normals from the block)."""
        cfg = self.config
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
        attitude = state.attitude
        if self._body_offset is not None:
            attitude = _perturb(attitude, *self._body_offset)
        return position, _perturb(attitude, sa * n[i + 3], sa * n[i + 4], sa * n[i + 5])

    def _capture_faulty(self, capture_time_s: float, frame: int, state: RigidBodyState) -> None:
        """:meth:`capture` with the faults of the config, past the dropouts and rate steps."""
        cfg, counts, last = self.config, self.counts, self._last
        latency = cfg.latency_s
        for start, value in cfg.latency_steps:
            if capture_time_s >= start - _TIME_TOLERANCE_S:
                latency = value
        if latency != cfg.latency_s:
            counts.latency_stepped += 1
        if last is not None and _inside(cfg.freezes, capture_time_s):
            counts.frozen += 1
            sample = PoseSample(capture_time_s, last.position_m, last.attitude, frame)
            self._queue.append((latency, sample))
            self._last = sample
            return
        (x, y, z), attitude = self._noisy(state)
        jumped = False
        for start, dx, dy, dz in cfg.jumps:
            if capture_time_s >= start - _TIME_TOLERANCE_S:
                x, y, z = x + dx, y + dy, z + dz
                jumped = True
        counts.jumped += jumped
        p = cfg.outlier_probability
        if p > 0.0 and self._rng.random() < p:
            counts.outliers += 1
            ux, uy, uz = self._rng.standard_normal(3).tolist()
            norm = math.sqrt(ux * ux + uy * uy + uz * uz) or 1.0
            size = cfg.outlier_size_m / norm
            x, y, z = x + size * ux, y + size * uy, z + size * uz
        sample = PoseSample(capture_time_s, (x, y, z), attitude, frame)
        self._queue.append((latency, sample))
        self._last = sample

    def _rate_skips(self, capture_time_s: float) -> bool:
        """Whether a rate step lowers the rate so that no frame is due at this tick."""
        steps = self.config.rate_steps
        active = -1
        for index, (start, _) in enumerate(steps):
            if capture_time_s >= start - _TIME_TOLERANCE_S and (active < 0 or start >= steps[active][0]):
                active = index
        if active < 0:
            return False
        start, rate_hz = steps[active]
        slot = math.floor((capture_time_s - start + _TIME_TOLERANCE_S) * rate_hz)
        if (active, slot) == self._rate_slot:
            self.counts.rate_skipped += 1
            return True
        self._rate_slot = (active, slot)
        return False

    def due(self, time_s: float) -> list[PoseSample]:
        """Frames with ``capture_time_s + latency_s <= time_s`` (s), oldest first.

        They are removed from the queue: each frame is delivered once.
        """
        out: list[PoseSample] = []
        queue = self._queue
        while queue:
            latency, sample = queue[0]
            if sample.capture_time_s > time_s - latency + _TIME_TOLERANCE_S:
                break
            out.append(sample)
            queue.popleft()
        return out

    def _dropped(self, capture_time_s: float) -> bool:
        if _inside(self.config.scheduled_dropouts, capture_time_s):
            self.counts.scheduled_dropped += 1
            return True
        if capture_time_s < self._burst_end_s - _TIME_TOLERANCE_S:
            self.counts.random_dropped += 1
            return True
        p = self.config.dropout_probability
        if p > 0.0 and self._rng.random() < p:
            self._burst_end_s = capture_time_s + self._rng.exponential(self.config.dropout_mean_s)
            self.counts.random_dropped += 1
            return True
        return False


def _inside(windows: tuple[tuple[float, float], ...], time_s: float) -> bool:
    """Whether ``time_s`` lies in one of the half-open windows ``[start, start + duration)``."""
    for start, duration in windows:
        if start - _TIME_TOLERANCE_S <= time_s < start + duration - _TIME_TOLERANCE_S:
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
