"""The fault reports of one tick: causes present, the tick's event, and the latch they trip.

Every finding of the safety layer's checks ends in one of the methods of
:class:`TickFaults`: :meth:`~TickFaults.bad` (a bad signal: a latched fault
and a cause), :meth:`~TickFaults.over` (a debounced over-limit condition: a
cause, a fault once debounced), :meth:`~TickFaults.cause` (a cause without a
fault: stale data, |F_T| above the hard limit), :meth:`~TickFaults.trip` (a
fault without a cause kept for the reset). The causes of the last checked tick
decide whether a reset may leave the FAULT state; the first report of a tick
is its event (the ring row's text).
"""

from __future__ import annotations

from typing import Any

from ..errors import SafetyFault
from .latch import FaultLatch

__all__ = ["TickFaults"]


class TickFaults:
    """The causes and the event of the tick being checked, and the latch their faults go to.

    Args:
        latch: The fault latch.
    """

    def __init__(self, latch: FaultLatch):
        self.latch = latch
        #: Causes present on the last checked tick (key: signal or condition; value: why).
        self.causes: dict[str, str] = {}
        #: The tick's event: its first report ("" when none).
        self.event = ""
        #: Time stamped on the faults of this tick [s].
        self.t = 0.0

    def begin(self) -> None:
        """A new tick: no causes, no event."""
        self.event = ""
        if self.causes:
            self.causes = {}

    def bad(self, signal: str, reason: str, element: int | None, value: Any, limit: Any = None) -> None:
        """A bad ``signal`` (its ``element``, ``value``): a cause, and a latched fault."""
        at = f"[{element}]" if element is not None else ""
        self.causes[signal] = f"{signal}{at} {reason}: {value!r}"
        self.latch.trip(signal, reason, element=element, value=value, limit=limit, t=self.t)
        if not self.event:
            self.event = self.causes[signal]

    def over(
        self, key: str, signal: str, tripped: bool, reason: str, element: int | None, value: Any, limit: Any
    ) -> None:
        """A debounced over-limit condition (cause ``key``); a latched fault when ``tripped``."""
        self.causes[key] = f"{reason}: {value!r} (limit {limit!r})"
        if tripped:
            self.latch.trip(signal, reason, element=element, value=value, limit=limit, t=self.t)
            if not self.event:
                self.event = f"{signal} {reason}"

    def cause(self, key: str, why: str) -> None:
        """A cause present on this tick that is not itself a fault."""
        self.causes[key] = why

    def trip(
        self,
        signal: str,
        reason: str,
        event: str,
        *,
        element: int | None = None,
        value: Any = None,
        limit: Any = None,
        t: float | None = None,
    ) -> SafetyFault:
        """A latched fault (no cause kept); ``event`` becomes the tick's event when it has none."""
        f = self.latch.trip(signal, reason, element=element, value=value, limit=limit, t=self.t if t is None else t)
        if not self.event:
            self.event = event
        return f
