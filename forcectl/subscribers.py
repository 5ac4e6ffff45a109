"""Loop subscribers: what a control loop hands out per tick and per event, and the bounded delivery.

A :class:`Subscriber` (a live view, a logger, user code) gets every
:class:`LoopTick` and :class:`LoopEvent` of a :class:`~forcectl.loop.ControlLoop`
through a :class:`Subscription`: a bounded queue drained by the subscription's
own thread, so a slow subscriber never delays a control tick. When the queue is
full the newest item is dropped and counted (:attr:`Subscription.dropped`);
events are queued like ticks (a subscriber that falls behind may lose both, and
the count says so). An exception raised by the subscriber is counted and kept
(:attr:`Subscription.errors`, :attr:`Subscription.last_error`); delivery goes on.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ._checks import check_positive
from .errors import ConfigError, SafetyFault
from .hal.base import WrenchSample

if TYPE_CHECKING:
    from .controller import TickResult

__all__ = ["LoopEvent", "LoopTick", "Subscriber", "Subscription"]

_EMPTY: Mapping[str, Any] = MappingProxyType({})
_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)


class LoopTick(NamedTuple):
    """One control tick as the loop ran it (arrays are read-only; immutable like every tuple).

    The loop's own measurements are fields; what the controller computed is read
    through to its :class:`~forcectl.controller.TickResult` (``result``), so a
    tick costs one small tuple whatever a subscriber reads.

    Attributes:
        result: The controller's result of this tick.
        period_s: Time since the previous tick's start [s] (nan on the first tick).
        compute_s: Tick start to command sent, on the loop's clock [s].
        q: Measured joint positions (nq,) [rad or m].
        F_H: Estimated hand wrench at the tip, base axes (6,) [N, N*m].
        F_T: Estimated tissue force on the tool, base axes (3,) [N].
        engaged: The loop is engaged (an operator engaged it and has not disengaged).
        extra: Backend extras (e.g. the simulator's truth), column name -> value.
        wrist: The wrist sensor's newest sample at this tick, or None.
        drill: The drill sensor's newest sample at this tick, or None.
        drill_on: The drill runs this tick (operator request and safety interlock).
    """

    result: TickResult
    period_s: float
    compute_s: float
    q: NDArray[np.float64]
    F_H: NDArray[np.float64]
    F_T: NDArray[np.float64]
    engaged: bool
    extra: Mapping[str, Any] = _EMPTY
    wrist: WrenchSample | None = None
    drill: WrenchSample | None = None
    drill_on: bool = False

    @property
    def t(self) -> float:
        """Tick time on the loop's clock [s]."""
        return self.result.t

    @property
    def dq(self) -> NDArray[np.float64]:
        """Commanded joint velocities (nv,) [rad/s or m/s]."""
        return self.result.dq

    @property
    def force_norm(self) -> float:
        """|F_T| [N]."""
        return self.result.force_norm

    @property
    def sigma(self) -> float:
        """Gain used."""
        return self.result.sigma

    @property
    def regime(self) -> str:
        """Gain-schedule regime ("free", "contact", "decay")."""
        return self.result.regime

    @property
    def operating(self) -> str | None:
        """Operating structure, or None."""
        return self.result.operating

    @property
    def U(self) -> float:
        """Force threshold in force [N]."""
        return self.result.U

    @property
    def safety_limit(self) -> float:
        """U + safety margin [N]."""
        return self.result.safety_limit

    @property
    def distances(self) -> NDArray[np.float64]:
        """Signed distances to the structures (table order) [m]."""
        return self.result.distances

    @property
    def tip_base(self) -> NDArray[np.float64]:
        """Tool tip in the robot base frame (3,) [m] (nan when q was invalid)."""
        tip = self.result.tip
        return tip if tip is not None else _NAN3

    @property
    def tip_patient(self) -> NDArray[np.float64] | None:
        """Tool tip in the patient frame (3,) [m], or None without a twin."""
        tw = self.result.twin
        return tw.tip_patient if tw is not None else None

    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self.result.fault

    @property
    def drill_enabled(self) -> bool:
        """The safety layer allows the drill (False in the fault state)."""
        return self.result.drill_enabled

    @property
    def recovery(self) -> bool:
        """The command is a fault-recovery withdrawal."""
        return self.result.recovery

    @property
    def stopped(self) -> bool:
        """The command was forced to zero (or to the recovery command)."""
        return self.result.stopped

    @property
    def report(self) -> str:
        """What the safety layer limited or why it stopped ("" when nothing)."""
        return self.result.report


@dataclass(frozen=True)
class LoopEvent:
    """Something that happened in the loop.

    Attributes:
        t: Time on the loop's clock [s].
        kind: "engage", "disengage", "fault", "reset", "reset_refused", "regime",
            "overrun", "stale", "recovery", "stop", "tare", "subscriber".
        detail: One line for people.
        fields: Machine-readable details (for "fault": the SafetyFault's signal,
            reason, element, value, limit, t).
    """

    t: float
    kind: str
    detail: str = ""
    fields: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)


@runtime_checkable
class Subscriber(Protocol):
    """What a loop subscriber implements (called on the subscription's thread)."""

    def on_tick(self, tick: LoopTick) -> None:
        """One control tick."""
        ...

    def on_event(self, event: LoopEvent) -> None:
        """One loop event."""
        ...


_STOP = object()


class Subscription:
    """A subscriber attached to a loop: a bounded queue and the thread that drains it.

    Args:
        subscriber: The subscriber (``on_tick`` / ``on_event``).
        queue_size: Items (ticks and events) the queue holds before dropping.
        name: Thread name.
    """

    def __init__(self, subscriber: Subscriber, queue_size: int = 256, name: str = "forcectl-subscriber"):
        if not callable(getattr(subscriber, "on_tick", None)) or not callable(getattr(subscriber, "on_event", None)):
            raise ConfigError("subscriber", type(subscriber).__name__, "expected on_tick(tick) and on_event(event)")
        size = int(check_positive("queue_size", queue_size))
        self.subscriber = subscriber
        self.queue_size = size
        self.dropped = 0
        self.delivered = 0
        self.errors = 0
        self.last_error: BaseException | None = None
        self._q: queue.Queue[Any] = queue.Queue(maxsize=size)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def offer(self, item: LoopTick | LoopEvent) -> bool:
        """Queue one tick or event without waiting; False (and counted in :attr:`dropped`) when full."""
        if self._closed:
            return False
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def _run(self) -> None:
        sub = self.subscriber
        get = self._q.get
        while True:
            item = get()
            if item is _STOP:
                return
            try:
                if type(item) is LoopTick:
                    sub.on_tick(item)
                else:
                    sub.on_event(item)
            except Exception as exc:  # a subscriber's bug must not stop the delivery (counted, kept)
                self.errors += 1
                self.last_error = exc
            self.delivered += 1

    def close(self, timeout_s: float = 2.0) -> bool:
        """Deliver what is queued, stop the thread (idempotent); False when it did not finish in time."""
        if not self._closed:
            self._closed = True
            try:
                self._q.put(_STOP, timeout=timeout_s)
            except queue.Full:
                return False
        self._thread.join(timeout_s)
        return not self._thread.is_alive()
