"""The one latched FAULT state and the ring buffer of recent ticks attached to it.

Every fault path of the safety layer ends here: :meth:`FaultLatch.trip` keeps
the *first* fault (later ones while latched are counted, not reported over
it), with a copy of the last ``history_length`` tick records (oldest first)
attached as ``SafetyFault.history``. Only :meth:`FaultLatch.clear` leaves the
state; the supervisor calls it from an explicit reset once the cause is gone.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, SafetyFault
from . import _kernels as K
from .limiter import DESCRIPTIONS

__all__ = ["FaultLatch", "TickRecord"]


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

    The ring buffer is a preallocated array, one row per tick (layout in
    :mod:`forcectl.safety._kernels`); :class:`TickRecord` s are built from it
    only when asked for (:attr:`history`, a trip). It has one row more than
    ``history_length``: the row at :attr:`head` is the tick being written (the
    supervisor's tick kernels fill it in place and move the ring on, or
    :meth:`commit` closes it), never part of the history.

    Args:
        history_length: Ticks kept in the ring buffer (default 50).
        nv: Joints per record (None: taken from the first record).
        rows: Optional float64 array (history_length + 1, ``ring_width(nv)``)
            to keep the ring in, and ``counters`` (2,): head and count; the
            supervisor passes views of its state buffer.
    """

    def __init__(
        self,
        history_length: int = 50,
        nv: int | None = None,
        *,
        rows: NDArray[np.float64] | None = None,
        counters: NDArray[np.float64] | None = None,
    ):
        self._n = int(history_length)
        self._slots = self._n + 1
        self._nv = 0
        self.rows = np.zeros((self._slots, 0))
        if nv is not None:
            self._allocate(int(nv))
            if rows is not None:
                if rows.shape != self.rows.shape or rows.dtype != np.float64:
                    raise ConfigError("rows", rows.shape, f"expected a float64 array of shape {self.rows.shape}")
                self.rows = rows
        self._ctr = np.zeros(2) if counters is None else counters
        if self._ctr.shape != (2,) or self._ctr.dtype != np.float64:
            raise ConfigError("counters", self._ctr.shape, "expected a float64 array of 2 elements")
        self._ctr[:] = 0.0
        self._events = [""] * self._slots
        self._fault: SafetyFault | None = None
        self._pending = False
        self.suppressed = 0

    def _allocate(self, nv: int) -> None:
        self._nv = nv
        self.rows = np.zeros((self._slots, K.ring_width(nv)))

    @property
    def head(self) -> int:
        """Index of the ring row being written."""
        return int(self._ctr[0])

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
        if self.rows.shape[1] == 0:
            self._allocate(dq.size)
        nv = self._nv
        row = self.rows[self.head]
        row[0] = rec.t
        flags = K.R_STOPPED if rec.stopped else 0
        for col, x, n, bit in (
            (1, rec.q, nv, K.R_Q),
            (1 + nv, rec.F_H, 6, K.R_FH),
            (7 + nv, rec.F_T, 3, K.R_FT),
            (10 + nv, rec.dq_des, nv, K.R_DQDES),
        ):
            if x is not None:
                row[col : col + n] = x
                flags |= bit
        row[10 + 2 * nv : 10 + 3 * nv] = dq
        row[10 + 3 * nv] = rec.sigma
        row[-1] = flags
        self.commit(rec.event)

    def commit(self, event: str) -> None:
        """Close the row at :attr:`head` (written in place) with its event text; the ring moves on."""
        h = self.head
        self._events[h] = event
        row = self.rows[h]
        row[-1] = int(row[-1]) | K.R_EVENT
        K.advance(self._ctr, self._slots)
        if self._pending:
            if self._fault is not None:
                self._fault.history = self.history
            self._pending = False

    @property
    def history(self) -> tuple[TickRecord, ...]:
        """The ring buffer, oldest first."""
        nv = self._nv
        out = []
        count = int(self._ctr[1])
        head = self.head
        for k in range(count):
            i = (head - count + k) % self._slots
            row = self.rows[i]
            flags = int(row[-1])
            dq = row[10 + 2 * nv : 10 + 3 * nv].copy()
            dq.flags.writeable = False
            event = self._events[i] if flags & K.R_EVENT else DESCRIPTIONS[(flags >> K.R_LIM_SHIFT) & 15]
            out.append(
                TickRecord(
                    float(row[0]),
                    row[1 : 1 + nv].copy() if flags & K.R_Q else None,
                    row[1 + nv : 7 + nv].copy() if flags & K.R_FH else None,
                    row[7 + nv : 10 + nv].copy() if flags & K.R_FT else None,
                    row[10 + nv : 10 + 2 * nv].copy() if flags & K.R_DQDES else None,
                    dq,
                    float(row[10 + 3 * nv]),
                    bool(flags & K.R_STOPPED),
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
