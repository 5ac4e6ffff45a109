"""The sensor samples of a tick: status word, timestamp, NaN/Inf, saturation and freshness per sensor.

The supervisor keeps one :data:`SENSOR` record per sensor in a table (one
row per sensor, stored as the records' bytes, in :class:`SensorTable`): the
sensor's saturation levels and its freshness watchdog (a
:data:`~forcectl.safety.freshness.WATCHDOG` record). The compiled
:func:`tick_sample` checks one sample against its row and returns a sample
code (the stream state and the :class:`SampleFlag` bits; decode it with
:func:`sample_state`, :func:`nonfinite_element`, :func:`saturated_element`);
:func:`observe_unseen` ages the rows no sample was given for. The tick kernel
(:func:`forcectl.safety.tick.check_tick`) calls both; the Python side turns
the codes into fault reports (:meth:`SensorTable.report_sample`,
:meth:`SensorTable.report_freshness`), the rare path.

A sample is anything with ``seq``, ``t``, ``status`` and ``wrench``
(``hal.WrenchSample``, :class:`~forcectl.safety.SensorReading`); the
``samples`` argument of a tick is normalised by :meth:`SensorTable.inputs`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._jit import njit
from .._records import record_bytes, records
from ..errors import ConfigError, InputError
from ._numeric import first_nonfinite
from .freshness import WATCHDOG, StreamState, observe, reset_watchdog, start_watchdog, stream_state
from .readings import readings_from
from .reports import TickFaults

__all__ = [
    "SENSOR",
    "NO_SAMPLE",
    "SampleArgs",
    "SampleFlag",
    "SampleInput",
    "SampleKind",
    "TickSampleArgs",
    "SensorTable",
    "nonfinite_element",
    "observe_unseen",
    "sample_state",
    "saturated_element",
    "tick_sample",
]

#: One sensor's row in the supervisor's sensor table.
SENSOR = np.dtype(
    [
        ("saturation", np.float64, (6,)),  # |reading_i| at or above this is saturated [N, N*m] (inf: no range)
        ("watchdog", WATCHDOG),  # the stream's freshness watchdog
    ],
    align=True,
)


class SampleKind(IntEnum):
    """What a tick hands the sample kernel for one sensor."""

    NONE = 0  # no sample available (seq None): the watchdog ages
    WRENCH = 1  # a sample with a (6,) wrench: NaN/Inf and saturation checked
    NO_WRENCH = 2  # a sample without a usable wrench (status and freshness only)
    REFUSED = 3  # not a sample (reported by Python): the watchdog does not see it


class SampleFlag(IntEnum):
    """Problems of a sample (bits of a sample code, besides its state and element fields)."""

    TS_BAD = 256  # non-finite timestamp: the sample is refused, the watchdog does not see it
    STATUS_ERROR = 512  # a status bit of the error mask is set
    STATUS_SATURATED = 1024  # ... and it is a saturation bit


# sample code layout: bits 0-1 the StreamState, bits 2-4 the first non-finite element + 1,
# bits 5-7 the first saturated element + 1 (0: none), then the SampleFlag bits
_STATE_BITS = 3
_NONFINITE_SHIFT = 2
_SATURATED_SHIFT = 5
_ELEMENT_BITS = 7
#: any of these bits: the sample has a problem to report
PROBLEM_BITS = ~_STATE_BITS


def sample_state(code: int) -> StreamState:
    """The stream state of a sample code."""
    return StreamState(code & _STATE_BITS)


def nonfinite_element(code: int) -> int | None:
    """The wrench element found NaN / Inf in a sample code, or None."""
    i = (code >> _NONFINITE_SHIFT) & _ELEMENT_BITS
    return i - 1 if i else None


def saturated_element(code: int) -> int | None:
    """The wrench element found at or above its saturation level in a sample code, or None."""
    i = (code >> _SATURATED_SHIFT) & _ELEMENT_BITS
    return i - 1 if i else None


@njit
def tick_sample(
    row: Any,
    kind: int,
    wrench: NDArray[np.float64],
    t: float,
    seq: int,
    has_ts: bool,
    ts: float,
    status: int,
    error_mask: int,
    saturation_mask: int,
) -> int:
    """One sample against its :data:`SENSOR` row at tick time ``t`` [s]: its sample code.

    Timestamp (a non-finite one refuses the sample), status word, then for a
    :attr:`SampleKind.WRENCH` the wrench (first NaN / Inf, else the first
    element at or above its saturation level), then the watchdog.
    """
    w = row["watchdog"]
    if kind == SampleKind.REFUSED:
        return int(w["state"])
    if kind == SampleKind.NONE:
        return observe(w, t, False, 0, False, math.nan)
    if has_ts and not math.isfinite(ts):
        return SampleFlag.TS_BAD | int(w["state"])
    code = 0
    if status & error_mask:
        code = SampleFlag.STATUS_SATURATED if status & saturation_mask else SampleFlag.STATUS_ERROR
    if kind == SampleKind.WRENCH:
        bad = first_nonfinite(wrench)
        if bad >= 0:
            code |= (bad + 1) << _NONFINITE_SHIFT
        else:
            levels = row["saturation"]
            for i in range(6):
                if abs(wrench[i]) >= levels[i]:
                    code |= (i + 1) << _SATURATED_SHIFT
                    break
    return code | observe(w, t, True, seq, has_ts, ts)


@njit
def _tick_sample_at(
    table: Any,
    slot: int,
    kind: int,
    wrench: NDArray[np.float64],
    t: float,
    seq: int,
    has_ts: bool,
    ts: float,
    status: int,
    error_mask: int,
    saturation_mask: int,
) -> int:
    row = table.view(SENSOR)[slot]
    return tick_sample(row, kind, wrench, t, seq, has_ts, ts, status, error_mask, saturation_mask)


@njit
def observe_unseen(table: Any, t: float, seen: int) -> tuple[bool, bool]:
    """Age every :data:`SENSOR` row of ``table`` whose bit is not set in ``seen``; (all fresh, any stale) over all rows."""
    fresh = True
    stale = False
    for r in range(table.shape[0]):
        w = table[r]["watchdog"]
        st = int(w["state"]) if (seen >> r) & 1 else observe(w, t, False, 0, False, math.nan)
        if st != StreamState.FRESH:
            fresh = False
        if st == StreamState.STALE:
            stale = True
    return fresh, stale


#: A sample as the tick kernel takes it: (table row, SampleKind, seq, has a timestamp, timestamp [s], status).
SampleArgs = tuple[int, int, int, bool, float, int]
#: No sample (row -1).
NO_SAMPLE: SampleArgs = (-1, 0, 0, False, math.nan, 0)


#: What the tick kernel takes as a tick's samples (:data:`forcectl.safety.tick.TickSamples`):
#: (sample0, wrench0, sample1, wrench1, the rows checked already, check freshness).
TickSampleArgs = tuple[SampleArgs, NDArray[np.float64], SampleArgs, NDArray[np.float64], int, bool]

#: One normalised sample of a tick (:meth:`SensorTable.inputs`): (:data:`SampleArgs`, its (6,)
#: float64 wrench, Python's (reason, value) for a sample refused or a wrench unusable, or None).
SampleInput = tuple[SampleArgs, NDArray[np.float64], "tuple[str, Any] | None"]


# the kinds as plain ints in the kernel's tuple (an enum member there would make numba type it the slow way)
_NONE_KIND, _WRENCH_KIND = int(SampleKind.NONE), int(SampleKind.WRENCH)
_NO_WRENCH_KIND, _REFUSED_KIND = int(SampleKind.NO_WRENCH), int(SampleKind.REFUSED)
_NO_WRENCH = np.zeros(6)
_SHAPE6 = (6,)
_asarray = np.asarray
_F64 = np.float64
_NO_WRENCH.setflags(write=False)
_STAND_IN = np.zeros(6)  # the wrench of an absent sample (row -1: never read; writable, as a caller's array is)


@dataclass
class SensorInfo:
    """What the supervisor knows of one sensor besides its table row.

    Attributes:
        name: Sensor name.
        slot: Its row in the table.
        calibrated_range: The calibrated range (6,) [N, N*m], or None.
        saturation_levels: The raw saturation levels (range x saturation fraction), or None.
        tared: It has a valid tare.
        saturated: A saturation is latched (until re-tared).
    """

    name: str
    slot: int
    calibrated_range: NDArray[np.float64] | None = None
    saturation_levels: list[float] | None = None
    tared: bool = False
    saturated: bool = False


class SensorTable:
    """The sensors of one supervisor: their :data:`SENSOR` rows and what the reports need.

    Args:
        stale_after_s: Age above which a stream is stale [s].
        fault_after_s: Age above which a stream is lost [s].
        saturation_fraction: Saturation level as a fraction of the calibrated range.
        masks: (status bits that make a sample invalid, status bits meaning saturation).
    """

    def __init__(self, stale_after_s: float, fault_after_s: float, saturation_fraction: float, masks: tuple[int, int]):
        self._stale, self._fault, self._fraction = stale_after_s, fault_after_s, saturation_fraction
        #: (error mask, saturation mask) of the status words.
        self.masks = masks
        #: The kernels' table: the bytes of one :data:`SENSOR` row per sensor (``forcectl._records``:
        #: a plain array types fast at a kernel call; replaced by a longer one when a sensor is added).
        self.table = record_bytes(SENSOR, 0)
        #: The sensors by name, in table order.
        self.info: dict[str, SensorInfo] = {}
        self._by_slot: list[SensorInfo] = []

    def add(self, name: str, calibrated_range: ArrayLike | None = None) -> SensorInfo:
        """Register a sensor (a new table row); its calibrated range (6,) [N, N*m] for the saturation check."""
        rng = None
        if calibrated_range is not None:
            rng = np.asarray(calibrated_range, dtype=np.float64).reshape(-1)
            if rng.size != 6 or not np.all(np.isfinite(rng)) or np.any(rng <= 0):
                raise ConfigError(f"sensors.{name}.calibrated_range", calibrated_range, "expected 6 finite values > 0")
        levels = None if rng is None else (rng * self._fraction).tolist()
        raw = record_bytes(SENSOR, 1)
        row = records(raw, SENSOR)[0]
        row["saturation"] = np.inf if levels is None else levels
        reset_watchdog(row["watchdog"], self._stale, self._fault)
        self.table = np.concatenate([self.table, raw])
        info = SensorInfo(name, len(self.info), rng, levels)
        self.info[name] = info
        self._by_slot.append(info)
        return info

    def get(self, name: str) -> SensorInfo:
        """A known sensor's info.

        Raises:
            ConfigError: an unknown sensor.
        """
        try:
            return self.info[name]
        except KeyError:
            raise ConfigError("sensor", name, f"unknown sensor; tracked: {list(self.info)}") from None

    def rows(self) -> NDArray[np.void]:
        """The table's :data:`SENSOR` rows (a view of :attr:`table`: writing it writes the state)."""
        return records(self.table, SENSOR)

    def check_extra(self, t: float, smp: SampleInput) -> int:
        """A sample beyond the two the tick kernel takes: :func:`tick_sample` on its row; its code."""
        (slot, kind, seq, has_ts, ts, status), wrench, _refusal = smp
        em, sm = self.masks
        return int(_tick_sample_at(self.table, slot, kind, wrench, t, seq, has_ts, ts, status, em, sm))

    def watchdog(self, name: str) -> Any:
        """The :data:`~forcectl.safety.freshness.WATCHDOG` record of a known sensor (a view of its row)."""
        return self.rows()[self.info[name].slot]["watchdog"]

    def start(self, t: float) -> None:
        """Start every sensor's age clock at ``t`` [s] (engage)."""
        for info in self.info.values():
            start_watchdog(self.rows()[info.slot]["watchdog"], t)

    # -- the tick's samples ----------------------------------------------------
    def inputs(
        self, t: float, samples: Any, faults: TickFaults
    ) -> tuple[list[SampleInput], TickSampleArgs, bool, list[int]]:
        """The samples of a tick for the tick kernel.

        ``samples``: a dict ``{sensor: sample or None}``, or what
        :func:`readings_from` takes (a ``samples`` that cannot be read is
        reported, and the tick then checks no freshness). The kernel takes two
        samples; a third or further one is checked here first, one call of
        :func:`tick_sample` each at tick time ``t`` [s].

        Returns:
            (the normalised samples, the kernel's :data:`TickSampleArgs`,
            whether Python refused one, the sample codes of the third and
            further samples).
        """
        if type(samples) is dict:  # other mappings through readings_from (missing fields default there)
            items: Any = samples.items()
        else:
            try:
                items = [(r.sensor, r) for r in readings_from(samples)]
            except InputError as exc:
                faults.bad(exc.signal, exc.reason, None, None)
                return [], (NO_SAMPLE, _STAND_IN, NO_SAMPLE, _STAND_IN, 0, False), False, []
        out: list[SampleInput] = []
        refused = False
        info = self.info
        for name, smp in items:
            entry = info.get(name)
            if entry is None:  # a new sensor, or a name that is not a str
                name = str(name)
                entry = info.get(name) or self.add(name)
            slot = entry.slot
            try:
                seq, ts, status, wrench = smp.seq, smp.t, smp.status, smp.wrench
            except AttributeError:
                sample = self._entry(slot, smp)  # None, or not a sample
                refused = refused or sample[2] is not None
                out.append(sample)
                continue
            if seq is None:
                out.append(((slot, _NONE_KIND, 0, False, math.nan, 0), _NO_WRENCH, None))
                continue
            why = None
            if wrench is None:
                kind, arr = _NO_WRENCH_KIND, _NO_WRENCH
            else:
                arr = _asarray(wrench, _F64)
                if arr.shape == _SHAPE6:
                    kind = _WRENCH_KIND
                else:
                    refused = True
                    kind, arr, why = _NO_WRENCH_KIND, _NO_WRENCH, ("expected a (6,) wrench", arr.shape)
            has_ts = ts is not None
            out.append(((slot, kind, int(seq), has_ts, float(ts) if has_ts else math.nan, int(status or 0)), arr, why))
        n = len(out)
        if n == 2:
            (a0, w0, _), (a1, w1, _) = out
            return out, (a0, w0, a1, w1, 0, True), refused, []
        seen = 0
        extra: list[int] = []
        if n > 2:
            extra = [self.check_extra(t, smp) for smp in out[2:]]
            for smp in out[2:]:
                seen |= 1 << smp[0][0]
        a0, w0 = (out[0][0], out[0][1]) if n else (NO_SAMPLE, _STAND_IN)
        a1, w1 = (out[1][0], out[1][1]) if n > 1 else (NO_SAMPLE, _STAND_IN)
        return out, (a0, w0, a1, w1, seen, True), refused, extra

    @staticmethod
    def _entry(slot: int, smp: Any) -> SampleInput:
        """A sample without the fields of one: None (no sample) or refused."""
        if smp is None:
            return (slot, _NONE_KIND, 0, False, math.nan, 0), _NO_WRENCH, None
        why = f"expected a WrenchSample or SensorReading, got {type(smp).__name__}"
        return (slot, _REFUSED_KIND, 0, False, math.nan, 0), _NO_WRENCH, (why, None)

    # -- reports (the rare path) ---------------------------------------------------
    def report_sample(self, smp: SampleInput, code: int, faults: TickFaults) -> None:
        """Report what :func:`tick_sample` found in one sample (its ``code``) and Python's refusal."""
        (slot, kind, _seq, _has_ts, ts, status), wrench, refusal = smp
        info = self._by_slot[slot]
        name = info.name
        if kind == SampleKind.REFUSED:
            assert refusal is not None
            faults.bad(name, refusal[0], None, refusal[1])
            return
        if code & SampleFlag.TS_BAD:
            faults.bad(name, "non-finite sample timestamp", None, ts)
            return
        if code & SampleFlag.STATUS_SATURATED:
            info.saturated = True
            info.tared = False
            faults.bad(name, "sensor saturated (status word)", None, status)
        elif code & SampleFlag.STATUS_ERROR:
            faults.bad(name, "sensor status error", None, status)
        if refusal is not None:
            faults.bad(name, refusal[0], None, refusal[1])
        bad = nonfinite_element(code)
        i = saturated_element(code)
        if bad is not None:
            faults.bad(name, "non-finite element", bad, float(wrench[bad]))
        elif i is not None:
            info.saturated = True
            info.tared = False
            levels = info.saturation_levels
            faults.bad(
                name,
                "reading at or above the saturation fraction of the calibrated range",
                i,
                float(wrench[i]),
                None if levels is None else levels[i],
            )

    def report_freshness(self, faults: TickFaults) -> str:
        """Stale streams as causes, lost ones as faults; returns the first stale one's reason ("" if none)."""
        hold = ""
        for name, info in self.info.items():
            w = self.rows()[info.slot]["watchdog"]
            st = stream_state(w)
            if st == StreamState.STALE:
                why = f"{name} stale: no new sample for {float(w['age_s']) * 1e3:.3g} ms"
                faults.cause(name, why)
                hold = hold or why
            elif st == StreamState.LOST:
                faults.bad(
                    name,
                    "no new sample (sequence number) within the fault deadline",
                    None,
                    float(w["age_s"]),
                    self._fault,
                )
        return hold
