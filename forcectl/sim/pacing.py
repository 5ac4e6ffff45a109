"""The session loop's time: its simulated clock (:class:`SessionClock`) and real-time pacing (:class:`RateLimiter`, :class:`TickStats`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from .._checks import check_positive
from ..hal.base import Clock

__all__ = ["RateLimiter", "SessionClock", "TickStats"]


@dataclass(frozen=True)
class TickStats:
    """Tick-time statistics of a :class:`RateLimiter`.

    Attributes:
        n: Ticks taken.
        overruns: Ticks that started after their deadline (missed deadlines are skipped).
        mean_period_s: Mean time between tick starts [s].
        max_period_s: Longest time between tick starts [s].
        max_lateness_s: Largest delay of a tick start after its deadline [s].
        rate_hz: Achieved rate 1 / mean_period_s [Hz].
    """

    n: int
    overruns: int
    mean_period_s: float
    max_period_s: float
    max_lateness_s: float
    rate_hz: float


class RateLimiter:
    """Keep a loop at ``rate_hz`` on ``clock``, scheduling each tick from the previous deadline.

    ``deadline_{k+1} = deadline_k + T`` (never ``now + T``, which drifts by the
    loop's own overhead). A tick that starts after its deadline counts as an
    overrun and the deadlines it missed are skipped (no burst of catch-up ticks).

    Args:
        rate_hz: Target rate [Hz].
        clock: Time source with ``now()`` [s] (``forcectl.hal.WallClock`` for hardware).
        sleep: Function sleeping a duration [s]; default ``time.sleep``. Tests
            inject one that advances a fake clock.
    """

    def __init__(self, rate_hz: float, clock: Clock, *, sleep: Callable[[float], None] | None = None):
        self.rate_hz = check_positive("rate_hz", rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.clock = clock
        self._sleep = sleep if sleep is not None else time.sleep
        self._deadline: float | None = None
        self._last_start: float | None = None
        self._n = 0
        self._overruns = 0
        self._sum_period = 0.0
        self._max_period = 0.0
        self._max_late = 0.0

    def wait(self) -> float:
        """Block until the next deadline; return the tick's start time [s] on the clock."""
        now = self.clock.now()
        if self._deadline is None:
            self._deadline = now
        else:
            self._deadline += self.period_s
            if now > self._deadline:
                self._overruns += 1
                late = now - self._deadline
                self._max_late = max(self._max_late, late)
                missed = math.floor(late / self.period_s)
                self._deadline += missed * self.period_s
            else:
                self._sleep(self._deadline - now)
                now = self.clock.now()
                self._max_late = max(self._max_late, now - self._deadline)
        if self._last_start is not None:
            dt = now - self._last_start
            self._sum_period += dt
            self._max_period = max(self._max_period, dt)
        self._last_start = now
        self._n += 1
        return now

    def stats(self) -> TickStats:
        """Statistics over the ticks so far."""
        intervals = max(self._n - 1, 0)
        mean = self._sum_period / intervals if intervals else math.nan
        return TickStats(
            self._n, self._overruns, mean, self._max_period, self._max_late, 1.0 / mean if intervals else math.nan
        )


class SessionClock:
    """The session's simulated time, set by the runner on its own grid (a SimClock without per-call checks)."""

    __slots__ = ("t",)

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        """The simulated time [s]."""
        return self.t

    def set(self, t: float) -> None:
        """Move to ``t`` [s] (the runner's grid: finite, increasing)."""
        self.t = t
