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

State: one record of :data:`WATCHDOG` per stream (a NumPy structured dtype,
fields and units below), updated in place by the compiled :func:`observe`;
:class:`FreshnessWatchdog` owns one, the safety supervisor keeps one per
sensor in its sensor table (:mod:`forcectl.safety.sensors`) and reads it with
the functions here (:func:`stream_state`, :func:`sample_counts`, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from .._jit import njit
from ..errors import ConfigError

__all__ = [
    "WATCHDOG",
    "FreshnessState",
    "FreshnessWatchdog",
    "SampleCounts",
    "StreamState",
    "observe",
    "reset_watchdog",
    "sample_counts",
    "start_watchdog",
    "stream_state",
]

FreshnessState = Literal["fresh", "stale", "lost", "waiting"]
"""A stream's freshness as a word (the names of :class:`StreamState`): waiting for its first sample, fresh, stale or lost."""


class StreamState(IntEnum):
    """The state of a stream after a tick, as the kernels return it (:attr:`name` lower-cased is the text)."""

    WAITING = 0  # no sample ever and the age clock not started
    FRESH = 1  # age <= stale_after_s
    STALE = 2  # stale_after_s < age <= fault_after_s
    LOST = 3  # age > fault_after_s

    @property
    def text(self) -> FreshnessState:
        """The state as text: "waiting", "fresh", "stale" or "lost"."""
        return _TEXT[self]


_TEXT: tuple[FreshnessState, ...] = ("waiting", "fresh", "stale", "lost")

#: One stream's watchdog state (a record; a 1-element array or a row of a table).
WATCHDOG = np.dtype(
    [
        ("has_seq", np.bool_),  # a sequence number was ever seen
        ("seq", np.int64),  # newest sequence number seen
        ("received", np.int64),  # new sequence numbers accepted
        ("lost", np.int64),  # sequence numbers skipped
        ("duplicated", np.int64),  # the newest seq again with a new timestamp
        ("out_of_order", np.int64),  # samples older than the newest (ignored)
        ("repeats", np.int64),  # ticks without a new sample
        ("state", np.int64),  # StreamState after the last tick
        ("has_t_new", np.bool_),  # t_new is set
        ("has_t_start", np.bool_),  # t_start is set
        ("sample_t", np.float64),  # the newest sample's own timestamp [s] (nan: none)
        ("t_new", np.float64),  # when the newest seq was taken [s] (its timestamp, or the tick time)
        ("t_start", np.float64),  # start of the age clock before any sample [s]
        ("age_s", np.float64),  # data age at the last tick [s] (inf before any data)
        ("stale_s", np.float64),  # stale_after_s + rounding tolerance [s]
        ("fault_s", np.float64),  # fault_after_s + rounding tolerance [s]
    ],
    align=True,
)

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


@njit
def observe(w: Any, t: float, has_seq: bool, seq: int, has_ts: bool, ts: float) -> int:
    """One tick of a watchdog on its :data:`WATCHDOG` record ``w``; returns the :class:`StreamState`.

    Args:
        w: The record (updated in place).
        t: Tick time [s].
        has_seq: A sample is available (``seq`` is its sequence number).
        seq: Its sequence number.
        has_ts: ``ts`` is the sample's timestamp [s].
        ts: The timestamp (used when finite and not after ``t``).
    """
    if has_seq:
        if not w["has_seq"] or seq > w["seq"]:
            if w["has_seq"]:
                w["lost"] += seq - w["seq"] - 1
            w["has_seq"] = True
            w["seq"] = seq
            w["received"] += 1
            raw = ts if has_ts else math.nan
            w["sample_t"] = raw
            w["t_new"] = raw if math.isfinite(raw) and raw <= t else t
            w["has_t_new"] = True
        elif seq == w["seq"]:
            if has_ts and ts != w["sample_t"] and math.isfinite(w["sample_t"]):
                w["duplicated"] += 1
                w["sample_t"] = ts
            else:
                w["repeats"] += 1
        else:
            w["out_of_order"] += 1
    else:
        w["repeats"] += 1
    if w["has_t_new"]:
        ref = w["t_new"]
    elif w["has_t_start"]:
        ref = w["t_start"]
    else:
        w["age_s"] = math.inf
        w["state"] = StreamState.WAITING
        return StreamState.WAITING
    age = t - ref
    if 0.0 > age:  # max(age, 0.0), keeping a NaN as Python's max does
        age = 0.0
    w["age_s"] = age
    if age > w["fault_s"]:
        st = StreamState.LOST
    elif age > w["stale_s"]:
        st = StreamState.STALE
    else:
        st = StreamState.FRESH
    w["state"] = st
    return st


@njit
def _observe_row(W: NDArray[Any], t: float, has_seq: bool, seq: int, has_ts: bool, ts: float) -> int:
    return observe(W[0], t, has_seq, seq, has_ts, ts)


def reset_watchdog(w: Any, stale_after_s: float, fault_after_s: float) -> None:
    """Forget a stream: its record ``w`` as new, with the two ages [s] (a sensor restart restarts its seq)."""
    for name in ("has_seq", "has_t_new", "has_t_start"):
        w[name] = False
    for name in ("seq", "received", "lost", "duplicated", "out_of_order", "repeats"):
        w[name] = 0
    w["state"] = StreamState.WAITING
    w["sample_t"] = w["t_new"] = w["t_start"] = math.nan
    w["age_s"] = math.inf
    w["stale_s"] = stale_after_s + _EPS
    w["fault_s"] = fault_after_s + _EPS


def start_watchdog(w: Any, t: float) -> None:
    """Start the age clock of record ``w`` at ``t`` [s] if the stream has not started it yet."""
    if not w["has_t_start"]:
        w["has_t_start"] = True
        w["t_start"] = float(t)


def stream_state(w: Any) -> StreamState:
    """The :class:`StreamState` of record ``w`` after its last tick."""
    return StreamState(int(w["state"]))


def sample_counts(w: Any) -> SampleCounts:
    """The integrity counters of record ``w``."""
    return SampleCounts(
        int(w["received"]), int(w["lost"]), int(w["duplicated"]), int(w["out_of_order"]), int(w["repeats"])
    )


class FreshnessWatchdog:
    """Tracks one sensor stream by sequence number and classifies each tick.

    The state is one :data:`WATCHDOG` record (:attr:`record`, a 1-element
    array) updated in place by the compiled :func:`observe`, the function the
    supervisor's tick kernel calls on its sensor table.

    Args:
        sensor: Sensor name used in reports ("wrist", "drill").
        stale_after_s: Age above which data is stale [s].
        fault_after_s: Age above which the stream is lost (fault) [s].
    """

    def __init__(self, sensor: str, stale_after_s: float = 0.010, fault_after_s: float = 0.020):
        self.sensor = sensor
        stale = check_positive("safety.stale_after_s", stale_after_s)
        fault = check_positive("safety.fault_after_s", fault_after_s)
        if not fault > stale:
            raise ConfigError("safety.fault_after_s", fault_after_s, f"must be > stale_after_s ({stale_after_s})")
        self._stale_after_s, self._fault_after_s = stale, fault
        #: The kernel's record: a 1-element :data:`WATCHDOG` array, owned by this watchdog.
        self.record = np.zeros(1, dtype=WATCHDOG)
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
        self.record[0]["stale_s"] = v + _EPS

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
        self.record[0]["fault_s"] = v + _EPS

    def reset(self) -> None:
        """Forget the stream (a sensor restart may start its sequence again)."""
        reset_watchdog(self.record[0], self._stale_after_s, self._fault_after_s)

    def start(self, t: float) -> None:
        """Start the age clock at ``t`` for a stream that has not delivered yet."""
        start_watchdog(self.record[0], t)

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
        st = _observe_row(
            self.record,
            float(t),
            seq is not None,
            0 if seq is None else int(seq),
            sample_t is not None,
            math.nan if sample_t is None else float(sample_t),
        )
        return _TEXT[st]

    # -- inspection ------------------------------------------------------------
    @property
    def stream_state(self) -> StreamState:
        """:class:`StreamState` after the last :meth:`observe`."""
        return stream_state(self.record[0])

    @property
    def state(self) -> FreshnessState:
        """State after the last :meth:`observe` ("fresh", "stale", "lost", "waiting")."""
        return self.stream_state.text

    @property
    def age_s(self) -> float:
        """Data age at the last :meth:`observe` [s] (inf before any data)."""
        return float(self.record[0]["age_s"])

    @property
    def last_seq(self) -> int | None:
        """Newest sequence number seen."""
        w = self.record[0]
        return int(w["seq"]) if w["has_seq"] else None

    @property
    def counts(self) -> SampleCounts:
        """Integrity counters so far."""
        return sample_counts(self.record[0])
