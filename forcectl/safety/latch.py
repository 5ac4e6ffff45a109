"""The one latched FAULT state and the ring buffer of recent ticks attached to it.

Every fault path of the safety layer ends here: :meth:`FaultLatch.trip` keeps
the *first* fault (later ones while latched are counted, not reported over
it), with a copy of the last ``history_length`` tick records (oldest first)
attached as ``SafetyFault.history``. Only :meth:`FaultLatch.clear` leaves the
state; the supervisor calls it from an explicit reset once the cause is gone.
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..errors import SafetyFault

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

    Args:
        history_length: Ticks kept in the ring buffer (default 50).
    """

    def __init__(self, history_length: int = 50):
        self._ring: deque[TickRecord] = deque(maxlen=history_length)
        self._fault: SafetyFault | None = None
        self._pending = False
        self.suppressed = 0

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
        self._ring.append(rec)
        if self._pending and self._fault is not None:
            self._fault.history = tuple(self._ring)
        self._pending = False

    @property
    def history(self) -> tuple[TickRecord, ...]:
        """The ring buffer, oldest first."""
        return tuple(self._ring)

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
                signal, reason, element=element, value=value, limit=limit, t=t, history=tuple(self._ring)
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
