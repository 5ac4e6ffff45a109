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

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import ConfigError
from . import _kernels as K

__all__ = ["FreshnessState", "FreshnessWatchdog", "SampleCounts"]

FreshnessState = Literal["fresh", "stale", "lost", "waiting"]

# Time comparisons tolerate this much rounding [s] (tick times are sums of floats).
_EPS = 1e-9
# state codes of the kernel (``_kernels.ST_*``) as names
_STATES: tuple[FreshnessState, ...] = ("waiting", "fresh", "stale", "lost")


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

    The state lives in one small float64 array updated in place by the
    compiled kernel :func:`forcectl.safety._kernels.observe` (the supervisor's
    per-sample kernel calls the same function); sequence numbers are exact up
    to 2**53.

    Args:
        sensor: Sensor name used in reports ("wrist", "drill").
        stale_after_s: Age above which data is stale [s].
        fault_after_s: Age above which the stream is lost (fault) [s].
        state: Optional float64 array of ``_kernels.W_SIZE`` elements to keep
            the state in (the supervisor passes a view of its sensor buffer).
    """

    def __init__(
        self,
        sensor: str,
        stale_after_s: float = 0.010,
        fault_after_s: float = 0.020,
        *,
        state: NDArray[np.float64] | None = None,
    ):
        self.sensor = sensor
        stale = check_positive("safety.stale_after_s", stale_after_s)
        fault = check_positive("safety.fault_after_s", fault_after_s)
        if not fault > stale:
            raise ConfigError("safety.fault_after_s", fault_after_s, f"must be > stale_after_s ({stale_after_s})")
        self._stale_after_s, self._fault_after_s = stale, fault
        self._w = np.zeros(K.W_SIZE) if state is None else state
        if self._w.shape != (K.W_SIZE,) or self._w.dtype != np.float64:
            raise ConfigError("state", self._w.shape, f"expected a float64 array of {K.W_SIZE} elements")
        self.reset()

    @property
    def stale_after_s(self) -> float:
        """Age of the newest sample beyond which the stream is stale [s] (assignable; < fault_after_s)."""
        return self._stale_after_s

    @stale_after_s.setter
    def stale_after_s(self, value: float) -> None:
        v = check_positive("safety.stale_after_s", value)
        if not self._fault_after_s > v:
            raise ConfigError("safety.stale_after_s", value, f"must be < fault_after_s ({self._fault_after_s})")
        self._stale_after_s = v
        self._w[K.W_STALE] = v + _EPS

    @property
    def fault_after_s(self) -> float:
        """Age beyond which the stream is lost and a fault latches [s] (assignable; > stale_after_s)."""
        return self._fault_after_s

    @fault_after_s.setter
    def fault_after_s(self, value: float) -> None:
        v = check_positive("safety.fault_after_s", value)
        if not v > self._stale_after_s:
            raise ConfigError("safety.fault_after_s", value, f"must be > stale_after_s ({self._stale_after_s})")
        self._fault_after_s = v
        self._w[K.W_FAULT] = v + _EPS

    def reset(self) -> None:
        """Forget the stream (a sensor restart may start its sequence again)."""
        w = self._w
        w[:] = 0.0
        w[K.W_SAMPLE_T : K.W_T_START + 1] = math.nan
        w[K.W_AGE] = math.inf
        w[K.W_STALE] = self.stale_after_s + _EPS
        w[K.W_FAULT] = self.fault_after_s + _EPS

    def start(self, t: float) -> None:
        """Start the age clock at ``t`` for a stream that has not delivered yet."""
        if not self._w[K.W_HAS_TSTART]:
            self._w[K.W_HAS_TSTART] = 1.0
            self._w[K.W_T_START] = float(t)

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
        st = K.observe(
            self._w,
            float(t),
            seq is not None,
            0 if seq is None else int(seq),
            sample_t is not None,
            math.nan if sample_t is None else float(sample_t),
        )
        return _STATES[st]

    # -- inspection ------------------------------------------------------------
    @property
    def state(self) -> FreshnessState:
        """State after the last :meth:`observe`."""
        return _STATES[int(self._w[K.W_STATE])]

    @property
    def age_s(self) -> float:
        """Data age at the last :meth:`observe` [s] (inf before any data)."""
        return float(self._w[K.W_AGE])

    @property
    def last_seq(self) -> int | None:
        """Newest sequence number seen."""
        return int(self._w[K.W_SEQ]) if self._w[K.W_HAS_SEQ] else None

    @property
    def counts(self) -> SampleCounts:
        """Integrity counters so far."""
        w = self._w
        return SampleCounts(
            int(w[K.W_RECEIVED]), int(w[K.W_LOST]), int(w[K.W_DUP]), int(w[K.W_OOO]), int(w[K.W_REPEATS])
        )
