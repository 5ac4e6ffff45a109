"""The supervisor's states and the operator's actions: engage, disengage, reset, tare, trip, deadline.

:class:`Engagement` is the part of :class:`~forcectl.safety.SafetySupervisor`
that moves between "disengaged", "engaged" and "fault" (latched): what may
start motion (engage: tared, unsaturated sensors, a valid q within its limits),
what may leave the fault (reset: no cause left on the last checked tick), and
the faults reported from outside the tick check (trip, the deadline monitor).
It works on the supervisor's own state (its latch, sensor table, tick record
and fault reports), set up by the supervisor's constructor.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, SafetyFault
from .command import CommandFinish
from .deadline import DeadlineMonitor, DeadlineStatus
from .force_monitor import end_run
from .freshness import SampleCounts, sample_counts
from .latch import FaultLatch, TickRecord
from .params import SafetyLimits, SafetyParams
from .reports import TickFaults
from .sensors import SensorTable
from .tick import clear_counts

__all__ = ["Engagement", "SafetyState"]

SafetyState = Literal["disengaged", "engaged", "fault"]
"""The supervisor's state: disengaged (zero velocity), engaged (commands pass) or fault (latched, zero velocity)."""


class Engagement:
    """States, engage / reset / tare / trip and the deadline of a supervisor (see the module docstring)."""

    params: SafetyParams
    limits: SafetyLimits
    latch: FaultLatch
    deadline: DeadlineMonitor
    _nv: int
    _S: NDArray[Any]
    _faults: TickFaults
    _finish: CommandFinish
    _sensors: SensorTable
    _registered: tuple[str, ...]
    _state: SafetyState
    _t_prev: float | None
    _last_deadline_missed: bool

    # -- state -----------------------------------------------------------------
    @property
    def state(self) -> SafetyState:
        """The state: "disengaged", "engaged" or "fault"."""
        return "fault" if self.latch.latched else self._state

    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self.latch.fault

    @property
    def engaged(self) -> bool:
        """True when engaged and not faulted."""
        return self.state == "engaged"

    @property
    def last_command(self) -> NDArray[np.float64]:
        """The previous command dq(k-1) [unit/s] (a copy)."""
        return self._finish.previous.copy()

    @property
    def moving(self) -> bool:
        """True when the previous command was not zero."""
        return bool(self._finish.previous.any())

    @property
    def history(self) -> tuple[TickRecord, ...]:
        """The ring buffer of the last ticks (oldest first)."""
        return self.latch.history

    def counts(self, sensor: str) -> SampleCounts:
        """Lost / duplicated / out-of-order counters of one sensor."""
        self._sensors.get(sensor)
        return sample_counts(self._sensors.watchdog(sensor))

    def sample_age(self, sensor: str) -> float:
        """Data age of a sensor at the last tick [s]."""
        self._sensors.get(sensor)
        return float(self._sensors.watchdog(sensor)["age_s"])

    @property
    def sensors(self) -> tuple[str, ...]:
        """Names of the sensors tracked."""
        return tuple(self._sensors.info)

    # -- tare ------------------------------------------------------------------
    def tare_allowed(self, dq_measured: ArrayLike | None = None) -> bool:
        """True when a tare is allowed: not engaged, and the robot still (|dq_i| <= standstill_speed)."""
        if self.engaged:
            return False
        if dq_measured is None:
            return True
        dq = np.asarray(dq_measured, dtype=np.float64)
        return bool(np.all(np.isfinite(dq)) and np.all(np.abs(dq) <= self.params.standstill_speed))

    def mark_tared(self, sensor: str, dq_measured: ArrayLike | None = None) -> None:
        """Record a valid tare (bias) of ``sensor``; clears its saturation latch.

        Raises:
            InputError: engaged, or the robot moving (``dq_measured`` above
                standstill_speed): a bias taken then would be wrong.
        """
        if not self.tare_allowed(dq_measured):
            raise InputError(
                "dq" if not self.engaged else "state",
                "tare refused: the robot must be disengaged and still",
                value=None if dq_measured is None else np.asarray(dq_measured).tolist(),
            )
        s = self._sensors.info.get(sensor) or self._sensors.add(sensor)
        s.tared = True
        s.saturated = False

    def is_tared(self, sensor: str) -> bool:
        """True when ``sensor`` has a valid tare."""
        return self._sensors.get(sensor).tared

    # -- engage / reset --------------------------------------------------------
    def engage(self, t: float, q: ArrayLike) -> None:
        """Start moving from the measured state ``q`` with zero velocity.

        Raises:
            SafetyFault: (not latched) refused: a fault is latched, a registered
                sensor is not tared or is saturated, or q is not finite / outside
                its limits.
        """
        t = float(t)
        if self.latch.latched:
            f = self.latch.fault
            signal, why = (f.signal, f.reason) if f is not None else ("state", "fault")
            raise SafetyFault(signal, f"engage refused: fault latched ({why})", t=t)
        if self.params.require_tare:
            for name in self._registered:
                if not self._sensors.info[name].tared:
                    raise SafetyFault(name, "engage refused: sensor has no valid tare", t=t)
        for name, s in self._sensors.info.items():
            if s.saturated:
                raise SafetyFault(name, "engage refused: saturation latched, re-tare the sensor", t=t)
        qv = np.asarray(q, dtype=np.float64)
        if qv.shape != (self._nv,):
            raise SafetyFault("q", f"engage refused: expected shape ({self._nv},)", value=qv.shape, t=t)
        bad = np.flatnonzero(~np.isfinite(qv))
        if bad.size:
            i = int(bad[0])
            raise SafetyFault("q", "engage refused: non-finite element", element=i, value=float(qv[i]), t=t)
        tol = self.params.joint_limit_tolerance
        out = np.flatnonzero(
            (qv < np.asarray(self.limits.q_lower) - tol) | (qv > np.asarray(self.limits.q_upper) + tol)
        )
        if out.size:
            i = int(out[0])
            lim = (float(self.limits.q_lower[i]), float(self.limits.q_upper[i]))
            raise SafetyFault(
                "q", "engage refused: outside the joint limits", element=i, value=float(qv[i]), limit=lim, t=t
            )
        self._restart()
        self._sensors.start(t)
        self._state = "engaged"

    def disengage(self) -> None:
        """Stop commanding motion (zero velocity from the next tick); not a fault."""
        self._state = "disengaged"

    def reset(self) -> None:
        """Leave the FAULT state once its cause is gone (the explicit operator action).

        The causes are judged on the last checked tick: every signal valid and
        in range, every sensor fresh with an OK status, saturated sensors
        re-tared, |F_T| within the force limit, the last timed tick on time.
        Faults reported from outside (:meth:`trip`) and solver failures are
        per-tick causes, re-checked on the next tick. The loop returns to the
        state it had before the fault ("engaged" or "disengaged") with the
        previous command set to zero, so motion restarts from zero velocity
        within the acceleration limit. Without a latched fault this does nothing.

        Raises:
            SafetyFault: reset refused, naming the cause still present.
        """
        if not self.latch.latched:
            return
        t = math.nan if self._t_prev is None else self._t_prev
        for name, s in self._sensors.info.items():
            if s.saturated:
                raise SafetyFault(name, "reset refused: saturation latched until the sensor is re-tared", t=t)
        if self._faults.causes:
            key, why = next(iter(self._faults.causes.items()))
            raise SafetyFault(key, f"reset refused: cause still present ({why})", t=t)
        if self._last_deadline_missed:
            raise SafetyFault("deadline", "reset refused: the last tick missed its deadline", t=t)
        self.latch.clear()
        self._restart()

    def _restart(self) -> None:
        """Motion restarts from zero: no previous command, no debounce counts, no run above the force limit."""
        s = self._S[0]
        s["command"]["dq_prev"] = 0.0
        clear_counts(s["checks"])
        end_run(s["force"])
        self._finish.solver_failures = 0

    def trip(
        self,
        signal: str,
        reason: str,
        *,
        element: int | None = None,
        value: Any = None,
        limit: Any = None,
        t: float | None = None,
    ) -> SafetyFault:
        """Latch a fault found outside the supervisor (twin, classifier, a missing signal).

        The current tick, if checked and not yet finished, becomes a stopping tick.

        Returns:
            The latched fault (the first one if already latched).
        """
        at = f"[{element}]" if element is not None else ""
        tt = None if t is None else float(t)
        return self._faults.trip(
            signal, reason, f"{signal}{at} {reason}", element=element, value=value, limit=limit, t=tt
        )

    # -- deadline -------------------------------------------------------------
    def report_tick_time(self, t_begin: float, t_end: float) -> DeadlineStatus:
        """Time one tick of the real-time loop (call after sending the command).

        A tick longer than deadline_factor * dt is a miss; deadline_misses in a
        row latch a fault (signal "deadline"), effective on the next tick.
        """
        st = self.deadline.record(t_begin, t_end)
        self._last_deadline_missed = st.missed
        if st.tripped:
            self.latch.trip(
                "deadline",
                f"{st.consecutive} consecutive ticks over {st.limit_s * 1e3:.3g} ms",
                value=st.duration_s,
                limit=st.limit_s,
                t=t_begin,
            )
        return st
