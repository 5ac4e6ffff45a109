"""Freshness watchdog: is a sensor's newest sample new, and how old is it?

Freshness is decided by the sample's sequence number, never by its value: a
stuck sensor repeating the same sample (same seq) is not fresh however plausible
its values look, and a sensor whose values happen to repeat but whose seq
advances is fresh.

Each control tick the watchdog is shown the newest sample available (its seq
and timestamp, or nothing). With ``t_new`` the timestamp of the newest
*new* sequence number seen, the data age at tick time t is ``t - t_new``:

- age > ``stale_after_s`` (default 10 ms, 2 periods at 200 Hz): stale, the
  admittance velocity is zero on this tick;
- age > ``fault_after_s`` (default 20 ms): a latched fault.

Integrity counters from the sequence numbers: ``lost`` (gaps: seq jumped by
more than one), ``duplicated`` (the same seq delivered again with a different
timestamp), ``out_of_order`` (a seq lower than the newest seen; ignored). Seeing
the same sample again on a later tick (the control loop at 500 Hz polls a 200 Hz
sensor) is ``repeats``, not an error, but it is not fresh either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .._checks import check_positive
from ..errors import ConfigError

__all__ = ["FreshnessState", "FreshnessWatchdog", "SampleCounts"]

FreshnessState = Literal["fresh", "stale", "lost", "waiting"]

# Time comparisons tolerate this much rounding [s] (tick times are sums of floats).
_EPS = 1e-9


@dataclass(frozen=True)
class SampleCounts:
    """Integrity counters of one sensor stream.

    Attributes:
        received: New sequence numbers accepted.
        lost: Sequence numbers skipped (never seen).
        duplicated: Re-deliveries of an already seen seq (with a new timestamp).
        out_of_order: Samples older than the newest one seen (ignored).
        repeats: Ticks that saw no new sample.
    """

    received: int = 0
    lost: int = 0
    duplicated: int = 0
    out_of_order: int = 0
    repeats: int = 0


class FreshnessWatchdog:
    """Tracks one sensor stream by sequence number and classifies each tick.

    Args:
        sensor: Sensor name used in reports ("wrist", "drill").
        stale_after_s: Age above which data is stale [s].
        fault_after_s: Age above which the stream is lost (fault) [s].
    """

    def __init__(self, sensor: str, stale_after_s: float = 0.010, fault_after_s: float = 0.020):
        self.sensor = sensor
        self.stale_after_s = check_positive("safety.stale_after_s", stale_after_s)
        self.fault_after_s = check_positive("safety.fault_after_s", fault_after_s)
        if not self.fault_after_s > self.stale_after_s:
            raise ConfigError("safety.fault_after_s", fault_after_s, f"must be > stale_after_s ({stale_after_s})")
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a sensor restart may start its sequence again)."""
        self._seq: int | None = None
        self._sample_t = math.nan
        self._t_new: float | None = None
        self._t_start: float | None = None
        self._received = 0
        self._lost = 0
        self._dup = 0
        self._ooo = 0
        self._repeats = 0
        self._age = math.inf
        self._state: FreshnessState = "waiting"

    def start(self, t: float) -> None:
        """Start the age clock at ``t`` for a stream that has not delivered yet."""
        if self._t_start is None:
            self._t_start = float(t)

    # -- per tick ------------------------------------------------------------
    def observe(self, t: float, seq: int | None, sample_t: float | None = None) -> FreshnessState:
        """Show the newest available sample at tick time ``t`` [s]; return the stream state.

        Args:
            t: Control tick time [s].
            seq: Sequence number of the newest available sample, or None when
                the sensor has not delivered anything.
            sample_t: The sample's timestamp [s] on the same clock; when None or
                later than ``t``, the tick time at which the new seq was first
                seen is used.

        Returns:
            "fresh" (age <= stale_after_s), "stale", "lost" (age > fault_after_s),
            or "waiting" (no sample ever and the age clock not started).
        """
        if seq is not None:
            seq = int(seq)
            if self._seq is None or seq > self._seq:
                if self._seq is not None:
                    self._lost += seq - self._seq - 1
                self._seq = seq
                self._received += 1
                raw = math.nan if sample_t is None else float(sample_t)
                self._sample_t = raw
                self._t_new = raw if math.isfinite(raw) and raw <= t else t
            elif seq == self._seq:
                if sample_t is not None and sample_t != self._sample_t and math.isfinite(self._sample_t):
                    self._dup += 1
                    self._sample_t = float(sample_t)
                else:
                    self._repeats += 1
            else:
                self._ooo += 1
        else:
            self._repeats += 1
        ref = self._t_new if self._t_new is not None else self._t_start
        if ref is None:
            self._age = math.inf
            self._state = "waiting"
            return self._state
        self._age = max(t - ref, 0.0)
        if self._age > self.fault_after_s + _EPS:
            self._state = "lost"
        elif self._age > self.stale_after_s + _EPS:
            self._state = "stale"
        else:
            self._state = "fresh"
        return self._state

    # -- inspection ------------------------------------------------------------
    @property
    def state(self) -> FreshnessState:
        """State after the last :meth:`observe`."""
        return self._state

    @property
    def age_s(self) -> float:
        """Data age at the last :meth:`observe` [s] (inf before any data)."""
        return self._age

    @property
    def last_seq(self) -> int | None:
        """Newest sequence number seen."""
        return self._seq

    @property
    def counts(self) -> SampleCounts:
        """Integrity counters so far."""
        return SampleCounts(self._received, self._lost, self._dup, self._ooo, self._repeats)
