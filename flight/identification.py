"""Step responses read from a flight's samples: rise time and overshoot.

A flight with an ``excitation:`` (:mod:`flight.excitation`) records, every tick, what was asked
(``roll_cmd_rad``, ``z_des_m``) and what the pose said (``roll_rad``, ``z_m``).
:func:`step_response` measures one step of such a record the way a control text does:

* the level before the step is the mean of the ``settle_s`` before it (for a roll step the last
  0.1 s: at hover the roll moves by degrees within half a second, and a level averaged over that
  long starts the response from where the vehicle no longer is);
* rise time: from 10 % to 90 % of the way from that level to the level asked for;
* overshoot: how far the response goes past the level asked for, over the step's own window,
  as a fraction of the step (0 when it never gets there);
* delay: from the step to 10 %.

The 10 % delay of a roll step flown on a wandering estimate moves with the roll the controller
held just before it (0.00-0.22 s over eight seeds of one emulated flight).  :func:`delay_and_lag`
measures the whole response instead: the delay and the first-order lag that carry the roll asked
for, all of it (the controller's roll before the step included), onto the roll flown, fitted over
the step and the second after it (on four of those seeds: one delay, lags within 5 ms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ROLL_SETTLE_S", "LoopFit", "StepResponse", "delay_and_lag", "delay_and_lag_of_samples", "step_of_samples",
           "step_response"]

ROLL_SETTLE_S = 0.1
"""The level a roll step starts from: the mean roll over this long before it, s."""


@dataclass(frozen=True, slots=True)
class StepResponse:
    """One measured step (times in s, levels in the response's unit)."""

    start_s: float
    before: float
    target: float
    rise_time_s: float
    overshoot: float
    delay_s: float
    peak: float

    def as_dict(self) -> dict[str, float]:
        return {"rise_time_s": self.rise_time_s, "overshoot": self.overshoot, "delay_s": self.delay_s,
                "before": self.before, "target": self.target, "peak": self.peak}


def step_response(t: NDArray[np.float64], response: NDArray[np.float64], start_s: float, target: float,
                  window_s: float, *, settle_s: float = 0.5) -> StepResponse:
    """Measure a step to ``target`` at ``start_s`` lasting ``window_s`` (see the module docstring).

    Raises
    ------
    ValueError
        No samples before the step or inside its window, or the response never reaches 90 %.
    """
    before_mask = (t >= start_s - settle_s) & (t < start_s)
    window = (t >= start_s) & (t < start_s + window_s)
    if before_mask.sum() < 2 or window.sum() < 5:
        raise ValueError(f"too few samples around the step at {start_s:g} s "
                         f"({int(before_mask.sum())} before, {int(window.sum())} in its {window_s:g} s)")
    before = float(np.mean(response[before_mask]))
    step = target - before
    if step == 0.0:
        raise ValueError("the step asks for the level the response already has")
    tw, rw = t[window], (response[window] - before) / step
    t10, t90 = _crossing(tw, rw, 0.1), _crossing(tw, rw, 0.9)
    if t10 is None or t90 is None:
        raise ValueError(f"the response to the step at {start_s:g} s never reaches 90 % "
                         f"(it reaches {100 * float(np.max(rw)):.0f} % in {window_s:g} s)")
    peak = float(np.max(rw))
    return StepResponse(start_s=start_s, before=before, target=target, rise_time_s=t90 - t10,
                        overshoot=max(peak - 1.0, 0.0), delay_s=t10 - start_s, peak=before + peak * step)


def _crossing(t: NDArray[np.float64], fraction: NDArray[np.float64], level: float) -> float | None:
    """First time ``fraction`` reaches ``level``, linearly between samples."""
    above = np.nonzero(fraction >= level)[0]
    if len(above) == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(t[0])
    f0, f1 = fraction[i - 1], fraction[i]
    return float(t[i - 1] + (level - f0) / (f1 - f0) * (t[i] - t[i - 1]))


def step_of_samples(samples: NDArray[np.float64], columns: Sequence[str], kind: str, start_s: float,
                    amplitude: float, duration_s: float) -> StepResponse:
    """The step of an ``excitation`` of ``kind`` (``roll_step`` or ``climb_step``) in a samples table.

    ``start_s`` and ``duration_s`` are mission times; ``amplitude`` is in radians or metres.
    """
    col = {name: i for i, name in enumerate(columns)}
    t = samples[:, col["mission_t_s"]]
    if kind == "roll_step":
        return step_response(t, samples[:, col["roll_rad"]], start_s, amplitude, duration_s, settle_s=ROLL_SETTLE_S)
    if kind == "climb_step":
        before = (t >= start_s - 0.5) & (t < start_s)
        reference = float(np.mean(samples[before, col["z_des_m"]])) if before.any() else float("nan")
        return step_response(t, samples[:, col["z_m"]], start_s, reference + amplitude, duration_s)
    raise ValueError(f"unknown step kind {kind!r}")


@dataclass(frozen=True, slots=True)
class LoopFit:
    """A loop's response as a delay and a first-order lag: ``y = a(t - delay_s) / (1 + lag_s s)``.

    ``rms`` is what the fit leaves, in the response's unit."""

    delay_s: float
    lag_s: float
    rms: float

    def as_dict(self) -> dict[str, float]:
        return {"response_delay_s": self.delay_s, "response_lag_s": self.lag_s, "response_rms": self.rms}


FIT_STEP_S = 0.002
"""Grid of the fit's delay and lag, s."""
FIT_DELAYS_S = (0.0, 0.4)
FIT_LAGS_S = (0.01, 0.6)
_FIT_RUN_IN_S = 1.5  # the filter runs this long before the fitted window, forgetting its start
_FIT_BEFORE_S = 0.3
_FIT_AFTER_S = 1.0


def delay_and_lag(t: NDArray[np.float64], asked: NDArray[np.float64], response: NDArray[np.float64],
                  start_s: float, end_s: float) -> LoopFit:
    """The delay and lag that best carry ``asked`` onto ``response`` around ``[start_s, end_s]``.

    Least squares over a grid (:data:`FIT_STEP_S`) of delays :data:`FIT_DELAYS_S` and lags
    :data:`FIT_LAGS_S`, fitted from 0.3 s before ``start_s`` to 1 s after ``end_s``.  Both signals
    are resampled every 5 ms, ``asked`` held from each sample to the next (a command holds until the
    next), ``response`` linearly; the lag is discretized as a trapezoid (no half-sample bias) and
    starts 1.5 s earlier from the response itself.

    Raises
    ------
    ValueError
        Fewer than 20 samples in the fitted window.
    """
    dt = 0.005
    t0, t1 = max(start_s - _FIT_BEFORE_S - _FIT_RUN_IN_S, float(t[0])), min(end_s + _FIT_AFTER_S, float(t[-1]))
    tu = np.arange(t0, t1, dt)
    fitted = tu >= start_s - _FIT_BEFORE_S
    if int(fitted.sum()) < 20 or int(((t >= start_s - _FIT_BEFORE_S) & (t <= t1)).sum()) < 20:
        raise ValueError(f"too few samples to fit the response around {start_s:g}-{end_s:g} s")
    y = np.interp(tu, t, response)
    lags = np.arange(FIT_LAGS_S[0], FIT_LAGS_S[1] + 1e-9, FIT_STEP_S)
    f = np.exp(-dt / lags)
    best = (math.inf, 0.0, 0.0)
    for delay in np.arange(FIT_DELAYS_S[0], FIT_DELAYS_S[1] + 1e-9, FIT_STEP_S):
        u = asked[np.clip(np.searchsorted(t, tu - delay, side="right") - 1, 0, len(t) - 1)]
        mid = 0.5 * (u[1:] + u[:-1])
        out = np.empty((len(tu), len(lags)))
        out[0] = y[0]
        for k in range(1, len(tu)):
            out[k] = f * out[k - 1] + (1.0 - f) * mid[k - 1]
        errors = np.mean((out[fitted] - y[fitted, None]) ** 2, axis=0)
        i = int(np.argmin(errors))
        if errors[i] < best[0]:
            best = (float(errors[i]), float(delay), float(lags[i]))
    return LoopFit(delay_s=best[1], lag_s=best[2], rms=math.sqrt(best[0]))


def delay_and_lag_of_samples(samples: NDArray[np.float64], columns: Sequence[str], start_s: float,
                             end_s: float) -> LoopFit:
    """:func:`delay_and_lag` of the roll flown (``roll_rad``) against the roll asked (``roll_cmd_rad``)."""
    col = {name: i for i, name in enumerate(columns)}
    t = samples[:, col["mission_t_s"]]
    return delay_and_lag(t, samples[:, col["roll_cmd_rad"]], samples[:, col["roll_rad"]], start_s, end_s)
