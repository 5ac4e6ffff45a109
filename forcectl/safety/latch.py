"""The one latched FAULT state and the ring buffer of recent ticks attached to it.

Every fault path of the safety layer ends here: :meth:`FaultLatch.trip` keeps
the *first* fault (later ones while latched are counted, not reported over
it), with a copy of the last ``history_length`` tick records (oldest first)
attached as ``SafetyFault.history``. Only :meth:`FaultLatch.clear` leaves the
state; the supervisor calls it from an explicit reset once the cause is gone.

The ring is one array of :func:`ring_dtype` records (named fields, units
below), written in place by :meth:`FaultLatch.record` and by the supervisor's
finish kernel (:func:`forcectl.safety.command.finish_tick`, at
:attr:`FaultLatch.head`, followed by :meth:`FaultLatch.advance`).
"""

from __future__ import annotations

import functools
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..errors import SafetyFault
from .limiter import DESCRIPTIONS

__all__ = ["FaultLatch", "RowFlag", "TickRecord", "ring_dtype"]


class RowFlag(IntEnum):
    """What a ring row holds (bits of its ``flags`` field)."""

    Q = 1  # q is recorded
    F_H = 2  # F_H is recorded
    F_T = 4  # F_T is recorded
    DQ_DES = 8  # the admittance command is recorded
    STOPPED = 16  # the tick commanded a stop
    EVENT = 32  # the row's event is a text of its own (else: the description of its limit flags)


@functools.cache
def ring_dtype(nv: int) -> np.dtype[Any]:
    """One ring row for ``nv`` joints (the same dtype object for the same nv)."""
    return np.dtype(
        [
            ("t", np.float64),  # tick time [s]
            ("q", np.float64, (nv,)),  # measured joint positions [unit]
            ("F_H", np.float64, (6,)),  # hand wrench [N, N*m]
            ("F_T", np.float64, (3,)),  # tool-tissue force [N]
            ("dq_des", np.float64, (nv,)),  # the admittance command before limiting [unit/s]
            ("dq", np.float64, (nv,)),  # the command sent [unit/s]
            ("sigma", np.float64),  # the gain used (nan: not computed)
            ("flags", np.int64),  # RowFlag bits
            ("limit_flags", np.int64),  # the limiter's LimitFlag bits of the tick
        ],
        align=True,
    )


class TickRecord(NamedTuple):
    """What one control tick saw and commanded (the ring-buffer entry).

    Attributes:
        t: Tick time [s].
        q: Measured joint positions [unit] (as received; may hold the bad value).
        F_H: Hand wrench (6,) [N, N*m], or None if not received.
        F_T: Tool-tissue force (3,) [N], or None.
        dq_des: The admittance command before limiting [unit/s], or None (not computed).
        dq: The command sent [unit/s].
        sigma: The gain used (nan when not computed).
        stopped: The tick commanded a stop.
        event: "" or what happened ("F_H[2] non-finite", "wrist stale", ...).
    """

    t: float
    q: NDArray[np.float64] | None
    F_H: NDArray[np.float64] | None
    F_T: NDArray[np.float64] | None
    dq_des: NDArray[np.float64] | None
    dq: NDArray[np.float64]
    sigma: float
    stopped: bool
    event: str


class FaultLatch:
    """Holds at most one latched :class:`SafetyFault` and the recent tick history.

    The ring buffer (:attr:`ring`) is a preallocated array of
    :func:`ring_dtype` records, one per tick; :class:`TickRecord` s are built
    from it only when asked for (:attr:`history`, a trip). It has one row more
    than ``history_length``: the row at :attr:`head` is the tick being written
    (the supervisor's finish kernel fills it in place and calls :meth:`advance`,
    or :meth:`record` writes it), never part of the history.

    Args:
        history_length: Ticks kept in the ring buffer (default 50).
        nv: Joints per record (None: taken from the first record).
    """

    def __init__(self, history_length: int = 50, nv: int | None = None):
        self._n = int(history_length)
        self._slots = self._n + 1
        self._nv = 0
        #: The ring rows (a :func:`ring_dtype` array of history_length + 1 rows; empty before nv is known).
        self.ring = np.zeros(0, dtype=ring_dtype(0))
        if nv is not None:
            self._allocate(int(nv))
        #: Index of the ring row being written.
        self.head = 0
        #: Rows of history in the ring (at most history_length).
        self.count = 0
        self._events = [""] * self._slots
        self._fault: SafetyFault | None = None
        self._pending = False
        self.suppressed = 0

    def _allocate(self, nv: int) -> None:
        self._nv = nv
        self.ring = np.zeros(self._slots, dtype=ring_dtype(nv))

    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self._fault

    @property
    def latched(self) -> bool:
        """True while in the FAULT state."""
        return self._fault is not None

    def record(self, rec: TickRecord) -> None:
        """Append one tick to the ring buffer.

        The first record after a trip is the tick that tripped; it is added to
        the fault's history too, so the history ends with the faulting tick.
        """
        dq = np.asarray(rec.dq, dtype=np.float64).reshape(-1)
        if self._nv == 0:
            self._allocate(dq.size)
        row = self.ring[self.head]
        row["t"] = rec.t
        flags = RowFlag.STOPPED if rec.stopped else 0
        for name, x, bit in (
            ("q", rec.q, RowFlag.Q),
            ("F_H", rec.F_H, RowFlag.F_H),
            ("F_T", rec.F_T, RowFlag.F_T),
            ("dq_des", rec.dq_des, RowFlag.DQ_DES),
        ):
            if x is not None:
                row[name] = x
                flags |= bit
        row["dq"] = dq
        row["sigma"] = rec.sigma
        row["flags"] = flags | RowFlag.EVENT
        row["limit_flags"] = 0
        self._events[self.head] = rec.event
        self.advance()

    def advance(self) -> None:
        """Close the row at :attr:`head` (written in place): the ring moves on."""
        self.head = (self.head + 1) % self._slots
        if self.count < self._n:
            self.count += 1
        if self._pending:
            if self._fault is not None:
                self._fault.history = self.history
            self._pending = False

    @property
    def history(self) -> tuple[TickRecord, ...]:
        """The ring buffer, oldest first."""
        out = []
        for k in range(self.count):
            i = (self.head - self.count + k) % self._slots
            row = self.ring[i]
            flags = int(row["flags"])
            dq = row["dq"].copy()
            dq.flags.writeable = False
            event = self._events[i] if flags & RowFlag.EVENT else DESCRIPTIONS[int(row["limit_flags"])]
            out.append(
                TickRecord(
                    float(row["t"]),
                    row["q"].copy() if flags & RowFlag.Q else None,
                    row["F_H"].copy() if flags & RowFlag.F_H else None,
                    row["F_T"].copy() if flags & RowFlag.F_T else None,
                    row["dq_des"].copy() if flags & RowFlag.DQ_DES else None,
                    dq,
                    float(row["sigma"]),
                    bool(flags & RowFlag.STOPPED),
                    event,
                )
            )
        return tuple(out)

    def trip(
        self,
        signal: str,
        reason: str,
        *,
        t: float,
        element: int | None = None,
        value: Any = None,
        limit: Any = None,
    ) -> SafetyFault:
        """Enter the FAULT state (if not already in it); return the latched fault."""
        if self._fault is None:
            self._fault = SafetyFault(
                signal, reason, element=element, value=value, limit=limit, t=t, history=self.history
            )
            self._pending = True
        else:
            self.suppressed += 1
        return self._fault

    def clear(self) -> None:
        """Leave the FAULT state (the caller has checked that the cause is gone)."""
        self._fault = None
        self._pending = False
        self.suppressed = 0
