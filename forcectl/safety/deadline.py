"""Deadline monitor for the real-time control loop (injected clock, no sleeping).

Every tick is timed: a tick whose duration (end - begin) exceeds
``factor * period``, or that starts more than ``factor * period`` after the
previous tick ended (the loop was not scheduled), is a deadline miss; ``max_consecutive`` misses in a row (default 5) trip a fault. A tick on
time resets the run of misses.

The monitor only watches; pacing the loop (each deadline from the previous
one, no drift, missed deadlines skipped and counted) is the job of one class,
:class:`forcectl.sim.pacing.RateLimiter`, which the real-time runner uses together
with this monitor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .._checks import check_positive
from ..errors import ConfigError, InputError
from ..hal.base import Clock

__all__ = ["Clock", "DeadlineMonitor", "DeadlineStatus"]


class DeadlineStatus(NamedTuple):
    """Timing of one tick (immutable).

    Attributes:
        t: Tick start time [s].
        duration_s: Tick duration [s].
        interval_s: Time since the previous tick start [s] (nan for the first tick).
        missed: The tick took longer than factor * period, or started that long
            after the previous one ended.
        consecutive: Misses in a row including this tick.
        tripped: consecutive reached the limit on this tick.
        limit_s: factor * period [s].
    """

    t: float
    duration_s: float
    interval_s: float
    missed: bool
    consecutive: int
    tripped: bool
    limit_s: float


class DeadlineMonitor:
    """Times control ticks against ``factor * period``.

    Args:
        period_s: Nominal control period [s] (1/500 at 500 Hz).
        factor: Miss threshold as a multiple of the period. Default 2.
        max_consecutive: Misses in a row that trip. Default 5.
        clock: Clock for :meth:`begin`/:meth:`end`; optional when using :meth:`record`.
    """

    def __init__(self, period_s: float, factor: float = 2.0, max_consecutive: int = 5, clock: Clock | None = None):
        self.period_s = check_positive("period_s", period_s)
        self.factor = check_positive("safety.deadline_factor", factor)
        if self.factor <= 1.0:
            raise ConfigError("safety.deadline_factor", factor, "must be > 1")
        if isinstance(max_consecutive, bool) or not isinstance(max_consecutive, int) or max_consecutive < 1:
            raise ConfigError("safety.deadline_misses", max_consecutive, "expected an integer >= 1")
        self.max_consecutive = max_consecutive
        self.limit_s = self.factor * self.period_s
        self.clock = clock
        self.reset()

    def reset(self) -> None:
        """Forget the history (counts)."""
        self._begin: float | None = None
        self._prev_begin: float | None = None
        self._prev_end: float | None = None
        self._consecutive = 0
        self.misses = 0
        self.ticks = 0
        self.max_duration_s = 0.0
        self.last: DeadlineStatus | None = None

    # -- clock-driven use -------------------------------------------------------
    def begin(self) -> float:
        """Mark the start of a tick (reads the clock); returns the time."""
        if self.clock is None:
            raise ConfigError("clock", None, "DeadlineMonitor.begin() needs a clock; use record(begin, end)")
        self._begin = float(self.clock.now())
        return self._begin

    def end(self) -> DeadlineStatus:
        """Mark the end of the tick started by :meth:`begin`; returns its status."""
        if self.clock is None or self._begin is None:
            raise ConfigError("clock", None, "end() without begin()")
        begin, self._begin = self._begin, None
        return self.record(begin, float(self.clock.now()))

    # -- pure use ------------------------------------------------------------------
    def record(self, t_begin: float, t_end: float) -> DeadlineStatus:
        """Record a tick that ran from ``t_begin`` to ``t_end`` [s]."""
        if not (math.isfinite(t_begin) and math.isfinite(t_end)):
            raise InputError("tick_time", "non-finite tick time", value=(t_begin, t_end))
        if t_end < t_begin:
            raise InputError("tick_time", "tick ends before it begins", value=(t_begin, t_end))
        duration = t_end - t_begin
        interval = math.nan if self._prev_begin is None else t_begin - self._prev_begin
        idle = 0.0 if self._prev_end is None else t_begin - self._prev_end
        self._prev_begin = t_begin
        self._prev_end = t_end
        limit = self.limit_s
        missed = duration > limit or idle > limit
        self.ticks += 1
        if missed:
            self._consecutive += 1
            self.misses += 1
        else:
            self._consecutive = 0
        if duration > self.max_duration_s:
            self.max_duration_s = duration
        n = self._consecutive
        # t, duration_s, interval_s, missed, consecutive, tripped, limit_s
        status = DeadlineStatus(t_begin, duration, interval, missed, n, n >= self.max_consecutive, limit)
        self.last = status
        return status

    @property
    def consecutive(self) -> int:
        """Misses in a row so far."""
        return self._consecutive
