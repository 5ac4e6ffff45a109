"""ControlLoop: one control tick against any robot, two force sensors and a clock.

The one composition of a tick, used by the simulator, the fault-injection
scenarios and the wall-clock runner (``forcectl run``)::

    robot.read_state()                            -> q (measured joints)
    wrist.latest(), drill.latest()                -> the newest samples (own timestamps)
    estimator.update(t, q, wrist, drill)          -> F_H (6,), F_T (3,), base frame
    controller.step(t, q, F_H, F_T, ...)          -> safety check, twin update (every tick,
                                                     stopped ones included), gain schedule,
                                                     admittance QP within the safety window,
                                                     safety finish; recovery after a force fault
    robot.command_velocity(dq, t)                 -> the command
    safety.report_tick_time(start, end)           -> the deadline monitor (clock time)
    drill switch <- drill request AND interlock   -> the drill is off in the fault state
    recorder.write_flat(row), subscribers         -> the recording and the observers

:class:`~forcectl.controller.SituationalAwareController` stays the pure per-tick
computation; the loop adds the hardware around it, the events and the
deadline accounting. The recorder (a :class:`~forcectl.io.recording.SessionRecorder`)
is written synchronously (it must see every tick); every other observer is a
:class:`~forcectl.subscribers.Subscription` with a bounded queue on its own thread.

Recorded columns (one row per tick, after the first tick fixed them): ``t``,
``q_i``, ``dq_i``, ``F_W_0..5`` and ``F_D_0..5`` (the raw wrist and drill
samples, zeros before the first), ``F_H_0..5``, ``F_T_0..2``, ``force_norm``,
``sigma``, ``regime``, ``operating``, ``U``, ``d_<structure>``, ``contact``
(|F_T| > C), ``drill_on``, ``fault`` ("signal: reason" or ""),
``tip_patient_0..2`` (nan without a twin), ``period_s``, ``compute_s``,
``recovery``, then the backend's extra columns (:class:`TickExtras`). Events
(engage, disengage, fault with the SafetyFault fields, reset, regime, overrun,
stale, recovery, stop) go to ``recorder.write_events`` and to the subscribers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError, ForceCtlError, SafetyFault
from .hal.base import Clock, ForceSensor, JointState, Robot, WrenchSample
from .subscribers import LoopEvent, LoopTick, Subscriber, Subscription

if TYPE_CHECKING:
    from .controller import SituationalAwareController, TickResult
    from .io.recording import SessionRecorder

__all__ = [
    "ControlLoop",
    "DrillSwitch",
    "Estimator",
    "LoopEvent",
    "LoopTick",
    "Subscriber",
    "Subscription",
    "TickExtras",
]

#: Frequent event kinds are written to the recording in batches: right after the recorder wrote its
#: EVENT_BATCH_CHUNKS-th chunk of ticks since the batch's first event (so no chunk of ticks is split,
#: and a session waits for the recorder's writer once per batch, not once per chunk with an event).
#: Regime, overrun and recovery are also recorded columns of their ticks (``regime``, ``period_s`` and
#: ``compute_s``, ``recovery``): a recording cut short loses these events of its last batch, not what they report.
EVENT_BATCH_CHUNKS = 20
#: ... and at the latest this many ticks after the batch's first event (2 s at 500 Hz).
EVENT_BATCH_TICKS = 1000
_BATCHED = frozenset({"regime", "overrun", "stale", "recovery"})
_MAX_PENDING = 64


class Estimator(Protocol):
    """What the loop needs from a force estimator (:class:`forcectl.hal.estimation.ForceEstimator` has it)."""

    def tare(
        self,
        q: ArrayLike,
        wrist: WrenchSample | Sequence[WrenchSample],
        drill: WrenchSample | Sequence[WrenchSample],
        *,
        dq: ArrayLike | None = None,
    ) -> None:
        """Take the sensor biases with the robot still and the tool unloaded."""
        ...

    def update(self, t: float, q: ArrayLike, wrist: WrenchSample | None, drill: WrenchSample | None) -> Any:
        """An estimate with ``F_H`` (6,) and ``F_T`` (3,), base frame."""
        ...


class DrillSwitch(Protocol):
    """The drill motor's enable line (a backend's; the loop switches it off in the fault state)."""

    def set_enabled(self, on: bool) -> None:
        """Switch the drill on (True) or off (False)."""
        ...


class TickExtras(Protocol):
    """Backend columns appended to every recorded row (e.g. the simulator's ground truth)."""

    columns: tuple[str, ...]

    def values(self, tick: TickResult) -> list[Any]:
        """The values of :attr:`columns` for this tick, in that order."""
        ...


class _Extra(Mapping[str, Any]):
    """A tick's backend extras: column name -> value, over the row the recorder also gets (no dict per tick)."""

    __slots__ = ("_index", "_values")

    def __init__(self, index: Mapping[str, int], values: list[Any]):
        self._index = index
        self._values = values

    def __getitem__(self, key: str) -> Any:
        return self._values[self._index[key]]

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)


_NO_EXTRA: Mapping[str, Any] = _Extra({}, [])


def _vec(name: str, n: int) -> list[str]:
    return [f"{name}_{i}" for i in range(n)]


def _fault_fields(f: SafetyFault) -> dict[str, Any]:
    return {
        "signal": f.signal,
        "reason": f.reason,
        "element": f.element,
        "value": f.value,
        "limit": f.limit,
        "fault_t": f.t,
    }


class ControlLoop:
    """Runs the controller against a robot and two force sensors, one :meth:`tick` per control period.

    The loop does not pace itself: the caller calls :meth:`tick` at the control
    rate (the simulator on its SimClock, :mod:`forcectl.lab` on the wall clock).

    Args:
        controller: The per-tick computation (its ``safety`` must know both sensors by name).
        robot: Any :class:`~forcectl.hal.Robot`.
        wrist: The handle (wrist) sensor: hand wrench plus tool weight.
        drill: The tool-side sensor: the tissue force.
        estimator: Turns the samples into F_H and F_T (``tare`` and ``update``).
        clock: The loop's time source (tick times, periods, compute time).
        timer: The clock that times the ticks (period, compute time, the deadline
            monitor) when it is not ``clock``: a simulation on a SimClock paced on
            the wall clock passes the wall clock here. Default: ``clock``.
        recorder: Written synchronously, one row per tick, events on its events channel.
        extras: Backend columns appended to every recorded row.
        distances: Signed distances [m] for a controller without a twin (fixed).
        drill_switch: The drill's enable line (None: the drill is not switched by the loop).
        overrun_factor: A period longer than this many control periods is an "overrun" event.
        time_ticks: Feed every tick's timing to the safety layer's deadline monitor
            (``report_tick_time``). A simulation on a SimClock that nothing advances
            during a tick may switch it off (its ticks take no time).
    """

    def __init__(
        self,
        controller: SituationalAwareController,
        robot: Robot,
        wrist: ForceSensor,
        drill: ForceSensor,
        *,
        estimator: Estimator,
        clock: Clock,
        timer: Clock | None = None,
        recorder: SessionRecorder | None = None,
        extras: TickExtras | None = None,
        distances: ArrayLike | None = None,
        drill_switch: DrillSwitch | None = None,
        overrun_factor: float = 2.0,
        time_ticks: bool = True,
    ):
        if not isinstance(robot, Robot):
            raise ConfigError("robot", type(robot).__name__, "expected a forcectl.hal.Robot")
        for role, s in (("wrist", wrist), ("drill", drill)):
            if not isinstance(s, ForceSensor):
                raise ConfigError(f"sensors.{role}", type(s).__name__, "expected a forcectl.hal.ForceSensor")
        if wrist.name == drill.name:
            raise ConfigError("sensors", wrist.name, "the wrist and drill sensors need different names")
        if controller.twin is None and distances is None:
            raise ConfigError("distances", None, "required when the controller has no digital twin")
        self.controller = controller
        self.safety = controller.safety
        self.robot = robot
        self.wrist = wrist
        self.drill = drill
        self.estimator = estimator
        self.clock = clock
        self.timer = timer if timer is not None else clock
        self.recorder = recorder
        self.extras = extras
        self.drill_switch = drill_switch
        self._distances = None if distances is None else np.asarray(distances, dtype=np.float64)
        self.dt = float(controller.dt)
        self.overrun_s = float(overrun_factor) * self.dt
        self.time_ticks = bool(time_ticks)
        self._names = (wrist.name, drill.name)
        self._subs: list[Subscription] = []
        self._pending: list[LoopEvent] = []
        # the pending events are written when the recorder has this many chunks, or at this tick count
        self._due_chunks = EVENT_BATCH_CHUNKS
        self._due_tick = EVENT_BATCH_TICKS
        self._engaged = False
        self._drill_request = True
        self._drill_on: bool | None = None  # unknown until the first tick switches it
        self._t_prev = math.nan
        self._prev_fault: SafetyFault | None = None
        self._prev_regime = ""
        self._prev_hold = False
        self._prev_recovery = False
        self._refused = ""
        self._zero6 = np.zeros(6)
        self._zero6.setflags(write=False)
        self._zero3 = np.zeros(3)
        self._zero3.setflags(write=False)
        self._zero6_list = [0.0] * 6
        self._nan3_list = [math.nan] * 3
        self.n_ticks = 0
        self.n_overruns = 0
        self.n_faults = 0
        self.last: LoopTick | None = None
        self.last_result: TickResult | None = None  # the controller's result of the last tick
        self._extra_cols = {c: i for i, c in enumerate(extras.columns)} if extras is not None else {}
        table = controller.table
        self._C = float(controller.gain_params.contact_threshold)
        self._n_struct = len(table)
        model = controller.model
        self._columns = (
            ["t", *_vec("q", model.nq), *_vec("dq", model.nv), *_vec("F_W", 6), *_vec("F_D", 6), *_vec("F_H", 6)]
            + [*_vec("F_T", 3), "force_norm", "sigma", "regime", "operating", "U", *(f"d_{n}" for n in table.names)]
            + ["contact", "drill_on", "fault", *_vec("tip_patient", 3), "period_s", "compute_s", "recovery"]
            + list(extras.columns if extras is not None else ())
        )

    # -- state -------------------------------------------------------------------
    @property
    def columns(self) -> tuple[str, ...]:
        """The recorded columns, in row order."""
        return tuple(self._columns)

    @property
    def engaged(self) -> bool:
        """True between :meth:`engage` and :meth:`disengage` / :meth:`stop`."""
        return self._engaged

    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self.controller.fault

    @property
    def drill_on(self) -> bool:
        """The drill runs (operator request and safety interlock, as of the last tick)."""
        return bool(self._drill_on)

    @property
    def subscriptions(self) -> tuple[Subscription, ...]:
        """The attached subscriptions."""
        return tuple(self._subs)

    # -- observers ---------------------------------------------------------------
    def subscribe(self, subscriber: Subscriber, *, queue_size: int = 256) -> Subscription:
        """Attach an observer: every tick and event through a bounded queue on its own thread."""
        sub = Subscription(subscriber, queue_size, name=f"forcectl-sub-{len(self._subs)}")
        self._subs.append(sub)
        return sub

    def unsubscribe(self, subscription: Subscription) -> None:
        """Detach and close a subscription (its queued items are delivered first)."""
        if subscription in self._subs:
            self._subs.remove(subscription)
        subscription.close()

    def event(self, kind: str, detail: str = "", t: float | None = None, **fields: Any) -> LoopEvent:
        """Emit an event to every subscriber and to the recorder's events channel.

        Faults, resets, engage / disengage and stops are written (and flushed) at
        once; the frequent kinds (regime, overrun, stale, recovery) are written in
        batches after the recorder's next chunk of ticks (at most
        :data:`EVENT_BATCH_CHUNKS` chunks, at most :data:`EVENT_BATCH_TICKS` ticks late):
        each write flushes the recording and waits for its writer, and one per regime
        change between chunks would double a session's chunks.
        """
        tt = self.clock.now() if t is None else float(t)
        ev = LoopEvent(tt, kind, detail, fields)
        if self.recorder is not None:
            if not self._pending:
                self._batch_due(self.recorder.n_chunks)
            self._pending.append(ev)
            if kind not in _BATCHED or len(self._pending) >= _MAX_PENDING:
                self.flush_events()
        for s in self._subs:
            s.offer(ev)
        return ev

    def _batch_due(self, chunks: int) -> None:
        """A batch of events starts now: written once the recorder has ``chunks + EVENT_BATCH_CHUNKS`` chunks, or overdue.

        The tick compares its counts with these two (no call per tick while events wait).
        """
        self._due_chunks = chunks + EVENT_BATCH_CHUNKS
        self._due_tick = self.n_ticks + EVENT_BATCH_TICKS

    def flush_events(self) -> None:
        """Write the pending events to the recording (in time order)."""
        rec = self.recorder
        pending, self._pending = self._pending, []
        if rec is None or rec.closed:
            return
        rec.write_events([(ev.t, ev.kind, ev.detail, ev.fields) for ev in pending])
        self._batch_due(rec.n_chunks)

    # -- operator actions --------------------------------------------------------
    def tare(
        self,
        wrist_samples: Sequence[WrenchSample],
        drill_samples: Sequence[WrenchSample],
        state: JointState | None = None,
    ) -> JointState:
        """Take the sensor biases with the robot still and nobody holding the tool.

        Args:
            wrist_samples: Wrist samples taken with the robot still (averaged).
            drill_samples: Drill samples taken likewise.
            state: The joint state during the samples (None: ``robot.read_state()``;
                a simulator passes the true state).

        Raises:
            SensorFault: the samples are flagged, missing or not steady.
            InputError: the robot is moving or engaged (refused by the safety layer).
        """
        st = self.robot.read_state() if state is None else state
        if not self.safety.tare_allowed(st.dq):
            self.safety.mark_tared(self.wrist.name, st.dq)  # refused: raises, naming the moving joints
        self.estimator.tare(st.q, list(wrist_samples), list(drill_samples), dq=st.dq)
        for name in self._names:
            self.safety.mark_tared(name, st.dq)
        self.event("tare", f"{len(wrist_samples)} wrist and {len(drill_samples)} drill samples")
        return st

    def engage(self) -> None:
        """Start the assistance from the measured state with zero velocity (the explicit operator action).

        Raises:
            SafetyFault: refused (a fault latched, a sensor not tared, q non-finite or outside its limits).
        """
        t = self.clock.now()
        q = self.robot.read_state().q
        self.controller.engage(t, q)
        if self.robot.is_stopped:
            self.robot.release()
        self._engaged = True
        self.event("engage", "assistance on", t=t)

    def disengage(self, detail: str = "operator") -> None:
        """Stop commanding motion (zero velocity from the next tick); not a fault."""
        self.safety.disengage()
        if self._engaged:
            self._engaged = False
            self.event("disengage", detail)

    def set_drill(self, on: bool) -> None:
        """The operator's drill request (the drill runs only while the safety layer also allows it)."""
        self._drill_request = bool(on)

    def reset(self) -> bool:
        """Try to leave the latched fault (the operator's reset); True when it succeeded.

        A refusal is reported once per distinct reason (event "reset_refused").
        """
        if self.controller.fault is None:
            return True
        try:
            self.controller.reset()
        except SafetyFault as exc:
            if exc.signal != self._refused:  # once per cause (the reason carries the changing value)
                self._refused = exc.signal
                self.event("reset_refused", exc.reason, signal=exc.signal)
            return False
        self._refused = ""
        self._prev_fault = None
        self.event("reset", "fault cleared")
        return True

    def stop(self, detail: str = "stop") -> None:
        """Zero velocity, drill off, robot stopped (latched by the robot), loop disengaged; safe at any moment."""
        t = self.clock.now()
        try:
            self.robot.command_velocity(np.zeros(self.robot.nv), t)
        finally:
            self.robot.stop()
            self._switch_drill(False)
            self.safety.disengage()
            was = self._engaged
            self._engaged = False
            if was or detail != "stop":
                self.event("stop", detail, t=t)

    def close(self) -> None:
        """Write the pending events; close every subscription (queued items delivered first); report drops."""
        self.flush_events()
        for s in self._subs:
            if s.dropped:
                self.event("subscriber", f"{type(s.subscriber).__name__} dropped {s.dropped} items", dropped=s.dropped)
        for s in self._subs:
            s.close()
        self._subs = []

    def _switch_drill(self, on: bool) -> None:
        if on != self._drill_on:
            self._drill_on = on
            if self.drill_switch is not None:
                self.drill_switch.set_enabled(on)

    # -- the tick ----------------------------------------------------------------
    def _estimate_failed(self, t: float, exc: ForceCtlError) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        signal = getattr(exc, "signal", getattr(exc, "parameter", "estimator"))
        self.safety.trip(str(signal), f"force estimation failed: {exc}", t=t)
        return self._zero6, self._zero3

    def tick(self, scheduled: float | None = None) -> LoopTick:
        """Run one control tick at the clock's current time; returns what it did.

        Args:
            scheduled: The tick's deadline on the timer [s] when paced: the deadline
                monitor then times it from the deadline (lateness plus compute), so a
                tick that starts late counts as a miss too.
        """
        t = self.clock.now()
        timer = self.timer
        t_begin = timer.now() if timer is not self.clock else t
        ctl = self.controller
        js = self.robot.read_state()
        q = js.q
        ws = self.wrist.latest()
        ds = self.drill.latest()
        try:
            est = self.estimator.update(t, q, ws, ds)
            F_H, F_T = est.F_H, est.F_T
        except ForceCtlError as exc:  # a malformed q or a missing tare: latched, the tick stops
            F_H, F_T = self._estimate_failed(t, exc)
        names = self._names
        res = ctl.step(
            t,
            q,
            F_H,
            F_T,
            self._distances,
            samples={names[0]: ws, names[1]: ds},
            drill_on=self._drill_request,
        )
        self.robot.command_velocity(res.dq, t)
        t_end = timer.now()
        compute = t_end - t_begin
        if self.time_ticks:
            self.safety.report_tick_time(t_begin if scheduled is None else min(scheduled, t_begin), t_end)
        drill_on = self._drill_request and res.drill_enabled
        if drill_on != self._drill_on:
            self._switch_drill(drill_on)
        period = t_begin - self._t_prev
        self._t_prev = t_begin
        self.last_result = res
        extras = self.extras
        xv = extras.values(res) if extras is not None else None
        extra = _Extra(self._extra_cols, xv) if xv is not None else _NO_EXTRA
        tick = LoopTick(res, period, compute, q, F_H, F_T, self._engaged, extra, ws, ds, drill_on)
        self.n_ticks += 1
        self.last = tick
        if (  # a transition or an overrun (most ticks have none: no call)
            res.fault is not self._prev_fault
            or res.regime != self._prev_regime
            or res.hold != self._prev_hold
            or res.recovery != self._prev_recovery
            or period > self.overrun_s
            or compute > self.overrun_s
        ):
            self._events(tick, res)
        rec = self.recorder
        if rec is not None:
            self._record(tick, xv)
            if self._pending and (rec.n_chunks >= self._due_chunks or self.n_ticks >= self._due_tick):
                self.flush_events()  # the batch's EVENT_BATCH_CHUNKS-th chunk of ticks is written (none split), or overdue
        for s in self._subs:
            s.offer(tick)
        return tick

    def _events(self, tick: LoopTick, res: TickResult) -> None:
        """Fault, regime, stale, recovery and overrun events of this tick (transitions only)."""
        f = res.fault
        t = res.t
        if f is not None and f is not self._prev_fault:
            self._prev_fault = f
            self.n_faults += 1
            self.event("fault", f"{f.signal}: {f.reason}", t=t, **_fault_fields(f))
        elif f is None:
            self._prev_fault = None
        if res.regime != self._prev_regime:
            if self._prev_regime:
                self.event("regime", f"{self._prev_regime} -> {res.regime}", t=t, regime=res.regime)
            self._prev_regime = res.regime
        if res.hold != self._prev_hold:
            self._prev_hold = res.hold
            if res.hold:
                self.event("stale", res.report, t=t)
        if res.recovery != self._prev_recovery:
            self._prev_recovery = res.recovery
            self.event("recovery", "withdrawal admitted" if res.recovery else "recovery ended", t=t, on=res.recovery)
        if tick.period_s > self.overrun_s or tick.compute_s > self.overrun_s:
            self.n_overruns += 1
            self.event(
                "overrun",
                f"period {tick.period_s * 1e3:.3g} ms, compute {tick.compute_s * 1e3:.3g} ms",
                t=t,
                period_s=tick.period_s,
                compute_s=tick.compute_s,
            )

    def _record(self, tick: LoopTick, xv: list[Any] | None) -> None:
        """One flat row in :attr:`columns` order (the recorder's fast path after the first tick)."""
        rec = self.recorder
        if rec is None or rec.closed:
            return
        res = tick.result
        ws, ds = tick.wrist, tick.drill
        d = res.distances.tolist()
        if len(d) != self._n_struct:
            d = (d + [math.nan] * self._n_struct)[: self._n_struct]
        f = res.fault
        tip = res.tip_patient  # not res.twin: the compiled tick's twin state is built only when read
        force_norm = res.force_norm
        row: list[Any] = [  # one list display: the values in column order, no call per group
            res.t,
            *tick.q.tolist(),
            *res.dq.tolist(),
            *(ws.wrench.tolist() if ws is not None else self._zero6_list),
            *(ds.wrench.tolist() if ds is not None else self._zero6_list),
            *tick.F_H.tolist(),
            *tick.F_T.tolist(),
            force_norm,
            res.sigma,
            res.regime,
            res.operating or "",
            res.U,
            *d,
            bool(force_norm > self._C),
            tick.drill_on,
            "" if f is None else f"{f.signal}: {f.reason}",
            *(tip.tolist() if tip is not None else self._nan3_list),
            tick.period_s,
            tick.compute_s,
            res.recovery,
            *(xv if xv is not None else ()),
        ]
        if rec.n_ticks:
            rec.write_flat(row)
        else:
            rec.write_tick(dict(zip(self._columns, row, strict=True)))

    def run_until(self, t_end: float, before_tick: Callable[[float], None] | None = None) -> int:
        """Tick on a :class:`~forcectl.hal.SimClock` every ``dt`` until ``t_end`` [s] (tests and scripts).

        ``before_tick(t)`` runs before each tick (advance a simulation to ``t``).
        Returns the number of ticks run.
        """
        clock = self.clock
        setter = getattr(clock, "set", None)
        if setter is None:
            raise ConfigError("clock", type(clock).__name__, "run_until needs a SimClock (set(t)); pace a wall clock")
        n = 0
        t = clock.now()
        while t <= t_end + 1e-12:
            setter(t)
            if before_tick is not None:
                before_tick(t)
            self.tick()
            n += 1
            t = t + self.dt
        return n
