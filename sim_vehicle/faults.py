"""Link faults: what a lossy radio does to the datagrams crossing it, one direction at a time.

:class:`LinkFaultConfig` holds the parameters (the ``--link-*`` options, shared by
``sim-vehicle`` and ``sim-fault-proxy``); :class:`LinkFaults` is the model of one
direction.  Each datagram offered with :meth:`LinkFaults.push` is, in this order:

1. lost in a burst (Gilbert-Elliott: from the good state a burst starts with
   probability ``burst_enter`` per datagram; in a burst every datagram is lost and the
   burst ends after each one with probability ``1 / burst_mean``, so burst lengths are
   geometric with mean ``burst_mean`` datagrams);
2. otherwise lost independently with probability ``loss``;
3. corrupted with probability ``corrupt``: one byte, uniformly chosen (from
   ``corrupt_from`` on), gets a different value;
4. duplicated with probability ``duplicate`` (the copy has its own delay);
5. delayed by ``delay_s`` plus uniform in ``[-jitter_s, +jitter_s]``, never below 0
   (jitter reorders datagrams);
6. held back behind the next datagram with probability ``reorder`` (released with it,
   just after it; at most :data:`REORDER_HOLD_MAX_S` if none follows).

:meth:`LinkFaults.pop_due` hands back what is due at a given time, in release order.
The model is pure: no sockets, no clock (time is passed in, in seconds of whatever
clock the caller keeps: simulated time in lockstep, the emulator's clock in real
time), and every draw comes from the injected ``numpy.random.Generator``: the same
seed and the same calls give the same sequence.  Every datagram draws the same
number of uniforms whatever happens to it, so one fault's outcome never shifts
another's.  What happened is counted in :attr:`LinkFaults.counts`.
"""

from __future__ import annotations

import argparse
import heapq
import math
from dataclasses import dataclass, fields
from typing import Generic, TypeVar

import numpy as np

from flight.errors import ConfigError

__all__ = [
    "DIRECTIONS",
    "REORDER_HOLD_MAX_S",
    "LinkFaultConfig",
    "LinkFaultCounts",
    "LinkFaults",
    "add_link_options",
    "link_config_from_args",
    "link_rng",
]

DIRECTIONS = ("both", "up", "down")
"""Where link faults act: both ways, up (offboard to vehicle) or down (vehicle to offboard)."""

REORDER_HOLD_MAX_S = 0.1
"""Longest a datagram held back for reordering waits for a successor, s."""

_T = TypeVar("_T")
_DRAWS = 10  # uniforms per datagram, whatever happens to it
_BLOCK = 512  # datagrams' draws per block taken from the generator
_EPS_S = 1e-9  # release times this close to ``now`` are due (sums of float ticks)
_RNG_STREAM = 0x4C494E4B  # "LINK": keeps the link's draws apart from the mocap's for one seed


@dataclass(frozen=True, slots=True)
class LinkFaultConfig:
    """Link fault parameters (all off by default).

    Attributes
    ----------
    loss:
        Independent loss probability per datagram, ``[0, 1]``.
    burst_enter:
        Probability per datagram that a loss burst starts, ``[0, 1]``.
    burst_mean:
        Mean burst length, datagrams (>= 1).
    delay_s:
        Fixed delay of every datagram, s (>= 0).
    jitter_s:
        Half-width of the uniform delay jitter, s (>= 0); a delay never goes below 0.
    reorder:
        Probability a datagram is held back behind the next one, ``[0, 1]``.
    duplicate:
        Probability a datagram is delivered twice, ``[0, 1]``.
    corrupt:
        Probability one byte of a datagram is changed, ``[0, 1]``.
    direction:
        ``both``, ``up`` (offboard to vehicle) or ``down`` (vehicle to offboard).

    Raises
    ------
    ConfigError
        A value out of range, naming its ``--link-*`` option and the fix.
    """

    loss: float = 0.0
    burst_enter: float = 0.0
    burst_mean: float = 1.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    direction: str = "both"

    def __post_init__(self) -> None:
        for name, option in (("loss", "--link-loss"), ("burst_enter", "--link-burst"), ("reorder", "--link-reorder"),
                             ("duplicate", "--link-duplicate"), ("corrupt", "--link-corrupt")):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ConfigError(option, name, f"must be a probability in [0, 1], got {value}",
                                  f"give e.g. {option} 0.1")
        if not (math.isfinite(self.burst_mean) and self.burst_mean >= 1.0):
            raise ConfigError("--link-burst", "burst_mean", f"the mean burst length must be >= 1 datagram, got "
                              f"{self.burst_mean}", "give ENTER:MEAN, e.g. --link-burst 0.01:5")
        for name, option in (("delay_s", "--link-delay"), ("jitter_s", "--link-jitter")):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 10.0):
                raise ConfigError(option, name, f"must be between 0 and 10 s, got {value}", f"give e.g. {option} 0.01")
        if self.direction not in DIRECTIONS:
            raise ConfigError("--link-direction", "direction", f"'{self.direction}' is not a direction",
                              "give both, up (offboard to vehicle) or down (vehicle to offboard)")

    @property
    def active(self) -> bool:
        """Whether any fault is asked for."""
        return bool(self.loss or self.burst_enter or self.delay_s or self.jitter_s or self.reorder
                    or self.duplicate or self.corrupt)

    def acts_on(self, direction: str) -> bool:
        """Whether faults act on ``direction`` (``up`` or ``down``)."""
        return self.active and self.direction in ("both", direction)

    def describe(self) -> str:
        """The faults asked for, as the options that ask for them."""
        parts = []
        for name, option in (("loss", "loss"), ("delay_s", "delay"), ("jitter_s", "jitter"), ("reorder", "reorder"),
                             ("duplicate", "duplicate"), ("corrupt", "corrupt")):
            value = getattr(self, name)
            if value:
                parts.append(f"{option} {value:g}")
        if self.burst_enter:
            parts.append(f"burst {self.burst_enter:g}:{self.burst_mean:g}")
        return ", ".join(parts) + f" ({self.direction})" if parts else "none"


@dataclass(slots=True)
class LinkFaultCounts:
    """What one direction's faults did (mutable, owned by its :class:`LinkFaults`)."""

    offered: int = 0
    """Datagrams offered to the link."""
    delivered: int = 0
    """Datagrams handed back by :meth:`LinkFaults.pop_due` (duplicates included)."""
    dropped: int = 0
    """Lost independently (``loss``)."""
    burst_dropped: int = 0
    """Lost in a burst."""
    bursts: int = 0
    """Bursts started."""
    delayed: int = 0
    """Delivered with a delay above 0 (copies included)."""
    reordered: int = 0
    """Delivered after a datagram offered later (by jitter or by a hold)."""
    duplicated: int = 0
    """Copies added."""
    corrupted: int = 0
    """Datagrams with one byte changed."""

    def describe(self) -> str:
        """The counters as one line."""
        return ", ".join(f"{f.name.replace('_', '-')} {getattr(self, f.name)}" for f in fields(self))


class LinkFaults(Generic[_T]):
    """One direction's link fault model (see the module docstring for what it does, in order).

    Parameters
    ----------
    config:
        The faults.
    rng:
        Every draw comes from it (see :func:`link_rng`).

    Each datagram carries a tag of the caller's (e.g. its sender), handed back with it.
    """

    def __init__(self, config: LinkFaultConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.counts = LinkFaultCounts()
        self._rng = rng
        self._draws: list[list[float]] = []
        self._row = 0
        self._in_burst = False
        self._exit_p = 1.0 / config.burst_mean
        self._seq = 0
        self._latest_delivered = -1
        self._heap: list[tuple[float, int, int, bytes, _T]] = []  # (release_s, order, seq (copy: -1 - seq), data, tag)
        self._order = 0
        self._held: list[tuple[float, int, bytes, _T]] = []  # (release_s, seq, data, tag) behind the next one

    @property
    def pending(self) -> int:
        """Datagrams waiting (delayed or held)."""
        return len(self._heap) + len(self._held)

    @property
    def next_due_s(self) -> float:
        """When the next waiting datagram is due, s (``inf``: none waits)."""
        due = self._heap[0][0] if self._heap else math.inf
        for release_s, _, _, _ in self._held:
            due = min(due, release_s + REORDER_HOLD_MAX_S)
        return due

    def push(self, data: bytes, tag: _T, now_s: float, *, corrupt_from: int = 0) -> None:
        """Offer one datagram at ``now_s``; it is lost, or waits for :meth:`pop_due`.

        ``corrupt_from``: bytes before this index are never corrupted (a stream's frame
        header, whose length byte tells where the next frame starts).
        """
        cfg = self.config
        counts = self.counts
        u = self._next_draws()
        seq = self._seq
        self._seq += 1
        counts.offered += 1
        # 1-2: loss, in bursts and independent.
        if self._in_burst or u[0] < cfg.burst_enter:
            if not self._in_burst:
                self._in_burst = True
                counts.bursts += 1
            counts.burst_dropped += 1
            if u[1] < self._exit_p:
                self._in_burst = False
            return
        if u[2] < cfg.loss:
            counts.dropped += 1
            return
        # 3: one byte changed to another value.
        if u[3] < cfg.corrupt and len(data) > corrupt_from:
            index = corrupt_from + min(int(u[4] * (len(data) - corrupt_from)), len(data) - corrupt_from - 1)
            changed = bytearray(data)
            changed[index] ^= 1 + min(int(u[5] * 255), 254)
            data = bytes(changed)
            counts.corrupted += 1
        # 5: delay and jitter (4, the copy, gets its own).
        release_s = now_s + self._delay(u[6])
        held = u[7] < cfg.reorder
        copy_s = now_s + self._delay(u[9]) if u[8] < cfg.duplicate else None
        if held:
            self._held.append((release_s, seq, data, tag))
        else:
            self._schedule(release_s, seq, data, tag)
            if self._held:  # 6: the held ones go just behind this one
                for held_s, held_seq, held_data, held_tag in self._held:
                    self._schedule(max(held_s, release_s), held_seq, held_data, held_tag)
                self._held.clear()
        if copy_s is not None:
            counts.duplicated += 1
            self._schedule(copy_s, -1 - seq, data, tag)

    def pop_due(self, now_s: float) -> list[tuple[bytes, _T]]:
        """The datagrams due at ``now_s``, in release order (offer order among equal times)."""
        if self._held and now_s + _EPS_S >= self._held[0][0] + REORDER_HOLD_MAX_S:
            # Nothing followed within the hold limit: released as they are.
            for held_s, held_seq, held_data, held_tag in self._held:
                self._schedule(held_s + REORDER_HOLD_MAX_S, held_seq, held_data, held_tag)
            self._held.clear()
        heap = self._heap
        out: list[tuple[bytes, _T]] = []
        counts = self.counts
        limit = now_s + _EPS_S
        while heap and heap[0][0] <= limit:
            _, _, seq, data, tag = heapq.heappop(heap)
            if seq >= 0:  # a copy (negative) does not count as reordered
                if seq < self._latest_delivered:
                    counts.reordered += 1
                self._latest_delivered = max(self._latest_delivered, seq)
            out.append((data, tag))
        counts.delivered += len(out)
        return out

    def _schedule(self, release_s: float, seq: int, data: bytes, tag: _T) -> None:
        self._order += 1
        heapq.heappush(self._heap, (release_s, self._order, seq, data, tag))

    def _delay(self, u: float) -> float:
        cfg = self.config
        delay = max(0.0, cfg.delay_s + (2.0 * u - 1.0) * cfg.jitter_s) if cfg.jitter_s else cfg.delay_s
        if delay > 0.0:
            self.counts.delayed += 1
        return delay

    def _next_draws(self) -> list[float]:
        if self._row >= len(self._draws):
            self._draws = self._rng.random((_BLOCK, _DRAWS)).tolist()
            self._row = 0
        row = self._draws[self._row]
        self._row += 1
        return row


def link_rng(seed: int, direction: str) -> np.random.Generator:
    """The generator of one direction's link faults for a run's ``seed`` (apart from the mocap's)."""
    return np.random.default_rng(np.random.SeedSequence([seed, _RNG_STREAM, DIRECTIONS.index(direction)]))


def add_link_options(parser: argparse.ArgumentParser) -> None:
    """Add the ``--link-*`` fault options to ``parser`` (read back with :func:`link_config_from_args`)."""
    group = parser.add_argument_group("link faults (seeded by --seed)")
    group.add_argument("--link-loss", type=float, default=0.0, metavar="P",
                       help="independent loss probability per datagram")
    group.add_argument("--link-burst", default=None, metavar="ENTER:MEAN",
                       help="loss bursts (Gilbert-Elliott): probability per datagram that a burst starts, mean "
                            "burst length in datagrams, e.g. 0.01:5")
    group.add_argument("--link-delay", type=float, default=0.0, metavar="S", help="delay of every datagram")
    group.add_argument("--link-jitter", type=float, default=0.0, metavar="S",
                       help="uniform delay jitter in [-S, +S] (never below 0 in all; reorders datagrams)")
    group.add_argument("--link-reorder", type=float, default=0.0, metavar="P",
                       help="probability a datagram is held back behind the next one")
    group.add_argument("--link-duplicate", type=float, default=0.0, metavar="P",
                       help="probability a datagram is delivered twice")
    group.add_argument("--link-corrupt", type=float, default=0.0, metavar="P",
                       help="probability one random byte of a datagram is changed")
    group.add_argument("--link-direction", default="both", metavar="both|up|down",
                       help="where the link faults act: up = offboard to vehicle, down = vehicle to offboard")


def link_config_from_args(args: argparse.Namespace) -> LinkFaultConfig:
    """The :class:`LinkFaultConfig` of parsed ``--link-*`` options.

    Raises
    ------
    ConfigError
        A malformed or out-of-range value, naming the option and the fix.
    """
    enter, mean = 0.0, 1.0
    if args.link_burst is not None:
        text = str(args.link_burst)
        first, sep, second = text.partition(":")
        try:
            enter, mean = float(first), float(second)
        except ValueError:
            sep = ""
        if not sep:
            raise ConfigError("--link-burst", "burst", f"expected ENTER:MEAN, got '{text}'",
                              "give the probability a burst starts and its mean length in datagrams, e.g. 0.01:5")
    return LinkFaultConfig(
        loss=args.link_loss, burst_enter=enter, burst_mean=mean, delay_s=args.link_delay, jitter_s=args.link_jitter,
        reorder=args.link_reorder, duplicate=args.link_duplicate, corrupt=args.link_corrupt,
        direction=args.link_direction,
    )
