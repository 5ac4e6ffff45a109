"""SafetySupervisor: the safety layer of one control loop, before and after every tick.

A tick is two calls around the admittance computation::

    chk = sup.check(t, q, F_H, F_T, distances, samples=samples)
    if chk.proceed:
        dq_des = solver.solve(chk.q, chk.F_H, sigma, dt, dq_lower=chk.dq_lower, dq_upper=chk.dq_upper, J=J)
        out = sup.finish(dq_des, J, sigma=sigma)          # or sup.solver_failed(err) on SolverError
    else:
        out = sup.finish(None)                            # the stop command
    robot.command_velocity(out.dq, t); drill_on &= out.drill_enabled

States: ``"disengaged"`` (zero command), ``"engaged"``, ``"fault"`` (latched:
zero command, drill disabled). What each condition does:

====================================  ==============================================
condition                             reaction
====================================  ==============================================
non-finite / wrong-shape t, q, F_H,   no computation, stop, latched fault naming the
F_T, distances, J, sigma, sample      signal, element and value (same tick)
sample status error bit               stop, latched fault (signal = sensor, value = status)
saturation (status bit or raw         stop, latched fault; stays latched until the
reading >= 1.05 x calibrated range)   sensor is re-tared (:meth:`mark_tared`)
no new seq for > stale_after_s        zero admittance velocity this tick (hold, not latched)
no new seq for > fault_after_s        latched fault (signal = sensor)
|F_T| > force_limit for > sustain     latched fault ("F_T", limit = force_limit)
|F_H|, |F_T| beyond plausible range,  latched fault after debounce_ticks consecutive
q beyond its limits + tolerance       ticks (a good tick resets the count)
solver failure / non-finite solution  stop this tick, report naming the constraint
                                      set; latched after debounce_ticks in a row
deadline_misses missed deadlines      latched fault ("deadline")
====================================  ==============================================

:meth:`reset` (the explicit operator action) leaves the FAULT state only when
none of the causes is present on the last checked tick (and saturated sensors
are re-tared); nothing else ever leaves it. After a reset the loop is back in
the state it had before the fault, with the previous command set to zero, so
motion restarts from zero velocity within the acceleration limit;
:meth:`engage` likewise starts from the measured state with zero velocity.
"Zero command" above is exact with the default immediate stop; with a finite
``stop_deceleration`` the command ramps down to zero along its path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConfigError, SolverError
from ..hal.base import STATUS_SATURATED
from ._numeric import first_nonfinite, first_nonfinite_2d, vector_or_reason
from .command import DQ_NOT_FINITE, CommandFinish, TickOutcome
from .deadline import Clock, DeadlineMonitor
from .engagement import Engagement, SafetyState
from .force_monitor import init_force_monitor
from .latch import FaultLatch
from .limiter import CommandLimiter
from .params import SafetyLimits, SafetyParams
from .reports import TickFaults
from .sensors import SampleInput, SensorTable
from .tick import (
    ALL_INPUTS,
    REPORTED,
    CheckFlag,
    InputBit,
    TickCheck,
    check_tick,
    init_checks,
    report_findings,
    tick_state_dtype,
)

__all__ = [
    "DEFAULT_ERROR_MASK",
    "DEFAULT_SATURATION_MASK",
    "LimitedRobot",
    "SafetyState",
    "SafetySupervisor",
    "TickCheck",
    "TickOutcome",
]

DEFAULT_SATURATION_MASK = STATUS_SATURATED
"""Status bits that mean "saturated" (``hal.STATUS_SATURATED``; ATI: load above 105 % of the range)."""
DEFAULT_ERROR_MASK = 0xFFFFFFFF
"""Status bits that make a sample invalid: every bit (``hal``: any status other than ``STATUS_OK``)."""


class LimitedRobot(Protocol):
    """What the supervisor needs from a robot model (``admittance.RobotModel`` has it)."""

    @property
    def velocity_limits(self) -> NDArray[np.float64]: ...  # noqa: D102

    @property
    def q_lower(self) -> NDArray[np.float64]: ...  # noqa: D102

    @property
    def q_upper(self) -> NDArray[np.float64]: ...  # noqa: D102


_SHAPE6, _SHAPE3 = (6,), (3,)
# the flags as plain ints: an enum member's lookup costs a tick more than the test it is used in
#: findings that take the reporting path of check()
_RARE = int(REPORTED | CheckFlag.SAMPLE | CheckFlag.NOT_FRESH)
_WINDOW = int(CheckFlag.WINDOW)
_ALL_INPUTS = int(ALL_INPUTS)
_NO_GIVEN: list[Any] = []  # no samples (never appended to)
_asarray = np.asarray
_F64 = np.float64
_isfinite = math.isfinite


def _valid_sigma(sigma: float | None) -> bool:
    return sigma is None or (math.isfinite(sigma) and sigma > 0)


class SafetySupervisor(Engagement):
    """Validation, freshness, limits, deadline and the latched fault of one control loop.

    State: the tick record (a 1-element :func:`~forcectl.safety.tick.tick_state_dtype`
    array: the tick check's thresholds and counts, the force monitor, the
    limits, the command record), the sensor table
    (:class:`~forcectl.safety.sensors.SensorTable`) and the fault latch's
    ring (:attr:`latch`); see the design page on the safety state.

    Args:
        limits: The resolved limits (see :meth:`SafetyParams.resolve`), or use
            :meth:`for_model`.
        params: The safety parameters the limits were resolved from.
        sensors: Names of the force sensors whose samples are checked ("wrist",
            "drill"); each must be tared before :meth:`engage` when
            ``params.require_tare``. Samples of other sensors are tracked
            (freshness, status) as they appear.
        calibrated_ranges: Per sensor, the calibrated range (6,) [N, N*m] for
            the raw saturation check.
        n_structures: Expected length of ``distances`` (None: any length).
        saturation_mask: Status bits meaning saturation.
        error_mask: Status bits that make a sample invalid.
        clock: Clock for the deadline monitor's begin()/end() (optional).
    """

    def __init__(
        self,
        limits: SafetyLimits,
        params: SafetyParams | None = None,
        *,
        sensors: Iterable[str] = (),
        calibrated_ranges: Mapping[str, ArrayLike] | None = None,
        n_structures: int | None = None,
        saturation_mask: int = DEFAULT_SATURATION_MASK,
        error_mask: int = DEFAULT_ERROR_MASK,
        clock: Clock | None = None,
    ):
        p = self.params = params if params is not None else SafetyParams()
        self.limits = limits
        self.limiter = CommandLimiter(limits)
        self._nv = nv = limits.nv
        self._n_structures = n_structures
        sat_mask = int(saturation_mask)
        err_mask = int(error_mask) | sat_mask
        self.deadline = DeadlineMonitor(limits.dt, p.deadline_factor, p.deadline_misses, clock=clock)
        self.latch = FaultLatch(p.history_length, nv)
        self._faults = TickFaults(self.latch)
        #: the tick record the kernels share (see tick.tick_state_dtype)
        self._S = np.zeros(1, dtype=tick_state_dtype(nv))
        s = self._S[0]
        init_checks(s["checks"], p, err_mask, sat_mask)
        init_force_monitor(s["force"], p.force_limit, p.force_sustain_s)
        s["limits"] = self.limiter.record[0]
        self._finish = CommandFinish(self._S, self.limiter, self.latch, self._faults, p.debounce_ticks)
        self._sensors = SensorTable(p.stale_after_s, p.fault_after_s, p.saturation_fraction, (err_mask, sat_mask))
        ranges = dict(calibrated_ranges or {})
        for name in dict.fromkeys(str(n) for n in sensors):
            self._sensors.add(name, ranges.pop(name, None))
        self._registered = tuple(self._sensors.info)
        for name, rng in ranges.items():
            if str(name) not in self._sensors.info:
                self._sensors.add(str(name), rng)
        self._spare = (np.zeros(nv), np.zeros(6), np.zeros(3))  # stand-ins for invalid inputs (never read)
        #: the command window of the checked tick (lower, upper) [unit/s], handed out by check()
        self._window = (np.zeros(nv), np.zeros(nv))
        self._shape_q = (nv,)
        self._shapes_J = ((6, nv), (3, nv))
        self._state: SafetyState = "disengaged"
        self._t_prev: float | None = None
        self._chk: TickCheck | None = None
        self._last_deadline_missed = False

    @classmethod
    def for_model(
        cls,
        model: LimitedRobot,
        params: SafetyParams | None = None,
        dt: float = 1 / 500,
        **kwargs: Any,
    ) -> SafetySupervisor:
        """Build from a robot model's velocity and position limits (``admittance.RobotModel``)."""
        p = params if params is not None else SafetyParams()
        limits = p.resolve(model.velocity_limits, model.q_lower, model.q_upper, dt)
        return cls(limits, p, **kwargs)

    # -- limits in force ---------------------------------------------------------
    @property
    def velocity_limits(self) -> NDArray[np.float64]:
        """|dq_i| caps [unit/s] (read-only)."""
        return self.limits.velocity

    @property
    def acceleration_limits(self) -> NDArray[np.float64]:
        """a_max per joint [unit/s^2] (read-only)."""
        return self.limits.acceleration

    @property
    def cartesian_speed_limit(self) -> float:
        """Tool-tip linear speed cap [m/s]."""
        return self.limits.cartesian_speed

    @property
    def force_limit(self) -> float:
        """Hard |F_T| limit [N]."""
        return self.limits.force

    # -- the tick -----------------------------------------------------------------
    def _bad_time(self, t_f: float) -> None:
        """Report a non-finite or backwards tick time ``t_f`` (the faults are stamped with the last good one)."""
        t_prev = self._t_prev
        faults = self._faults
        if _isfinite(t_f):
            faults.t = t_f
            faults.bad("t", f"time went backwards from {t_prev!r}", None, t_f)
        else:
            faults.t = t_prev if t_prev is not None else 0.0
            faults.bad("t", "non-finite tick time", None, t_f)

    def check(
        self,
        t: float,
        q: ArrayLike,
        F_H: ArrayLike,
        F_T: ArrayLike,
        distances: ArrayLike | None = None,
        *,
        samples: Any = None,
    ) -> TickCheck:
        """Validate every input of a tick and decide whether it may compute.

        The checks of the sensor samples, q, F_H and F_T and the command
        window are one compiled call (:func:`forcectl.safety.tick.check_tick`;
        a third or further sample is one more call each).

        Args:
            t: Tick time [s], finite and non-decreasing.
            q: Measured joint positions (nv,) [unit].
            F_H: Hand wrench (6,) [N, N*m], world axes at the tip.
            F_T: Tool-tissue force (3,) [N].
            distances: Signed distances to the structures [m], or None.
            samples: Sensor samples of this tick (see :func:`readings_from`), or None.

        Returns:
            A :class:`TickCheck`; call :meth:`finish` next, in every case.
        """
        faults = self._faults
        faults.begin()
        try:
            t_f = float(t)
        except (TypeError, ValueError):
            t_f = math.nan
        t_prev = self._t_prev
        if _isfinite(t_f) and (t_prev is None or t_f >= t_prev):
            faults.t = self._t_prev = t_f
        else:
            self._bad_time(t_f)
        if samples is None:  # no sensor information: the kernel checks no sample and no freshness
            given, kernel_samples, refused, extra = _NO_GIVEN, None, False, _NO_GIVEN
        else:
            given, kernel_samples, refused, extra = self._sensors.inputs(t_f, samples, faults)
        try:
            qa = _asarray(q, _F64)
            fa = _asarray(F_H, _F64)
            ta = _asarray(F_T, _F64)
            valid = qa.shape == self._shape_q and fa.shape == _SHAPE6 and ta.shape == _SHAPE3
        except (TypeError, ValueError):
            valid = False
        if not valid:  # one of them is bad: each converted (or reported) on its own
            return self._check_bad_inputs(t_f, (q, F_H, F_T), given, kernel_samples, refused, extra, distances)
        window = self._window
        code, force_norm = check_tick(
            t_f,
            (qa, fa, ta, _ALL_INPUTS, self._state == "engaged" and not self.latch.latched),
            kernel_samples,
            self._S,
            self._sensors.table,
            window,
        )
        if code & _RARE or refused or extra:
            checked = ((qa, None), (fa, None), (ta, None))
            chk = self._report_check(t_f, code, force_norm, given, extra, checked, distances)
        elif distances is None and code & _WINDOW:  # engaged, nothing found: the common tick
            chk = TickCheck(t_f, True, qa, fa, ta, None, force_norm, window[0], window[1], False, None, "")
        else:
            dist = None if distances is None else self._distances(distances)
            if code & _WINDOW and not self.latch.latched:  # engaged, nothing found (the distances may trip)
                chk = TickCheck(t_f, True, qa, fa, ta, dist, force_norm, window[0], window[1], False, None, "")
            else:
                chk = self._decide(t_f, code, [qa, fa, ta], dist, force_norm, "")
        self._chk = chk
        return chk

    def _check_bad_inputs(
        self,
        t_f: float,
        raw: tuple[Any, Any, Any],
        given: list[SampleInput],
        kernel_samples: Any,
        refused: bool,
        extra: list[int],
        distances: Any,
    ) -> TickCheck:
        """:meth:`check` of a tick whose q, F_H or F_T cannot be read as float64 arrays of their shapes.

        Each is converted on its own; the bad ones are reported (naming the
        signal and the shape or type found) and stand-ins are handed to the
        kernel, which then skips them (their :class:`InputBit` is not set).
        """
        found = [vector_or_reason(x, n) for x, n in zip(raw, (self._nv, 6, 3), strict=True)]
        (qa, q_err), (fa, fh_err), (ta, ft_err) = found
        valid = (0 if qa is None else InputBit.Q) | (0 if fa is None else InputBit.F_H)
        valid |= 0 if ta is None else InputBit.F_T
        spare = self._spare
        want_window = self._state == "engaged" and not self.latch.latched
        code, force_norm = check_tick(
            t_f,
            (
                spare[0] if qa is None else qa,
                spare[1] if fa is None else fa,
                spare[2] if ta is None else ta,
                int(valid),
                want_window,
            ),
            kernel_samples,
            self._S,
            self._sensors.table,
            self._window,
        )
        checked = ((qa, q_err), (fa, fh_err), (ta, ft_err))
        chk = self._report_check(t_f, code, force_norm, given, extra, checked, distances)
        self._chk = chk
        return chk

    def _report_check(
        self,
        t: float,
        code: int,
        force_norm: float,
        given: list[SampleInput],
        extra: list[int],
        inputs: tuple[tuple[NDArray[np.float64] | None, tuple[str, Any] | None], ...],
        distances: Any,
    ) -> TickCheck:
        """The rare path of :meth:`check`: report what was found, in the order of the checks; the decision."""
        faults = self._faults
        if given and (code & CheckFlag.SAMPLE or extra or any(smp[2] is not None for smp in given)):
            self._report_samples(given, extra)
        hold_reason = self._sensors.report_freshness(faults) if code & CheckFlag.NOT_FRESH else ""
        vals = self._report_inputs(code, inputs)
        dist = None if distances is None else self._distances(distances)
        if code & REPORTED:  # a range finding needs a finite q (q_range) or none
            q_checked = vals[0] if vals[0] is not None else self._spare[0]
            report_findings(code, force_norm, self._S[0]["checks"], q_checked, self.limits, self.params, faults)
        return self._decide(t, code, vals, dist, force_norm, hold_reason)

    def _report_samples(self, given: list[SampleInput], extra: list[int]) -> None:
        """Report what the sample checks found, in the order of the samples."""
        codes = [int(c) for c in self._S[0]["checks"]["sample_code"][: min(len(given), 2)]] + extra
        for smp, c in zip(given, codes, strict=True):
            self._sensors.report_sample(smp, c, self._faults)

    def _report_inputs(
        self,
        code: int,
        inputs: tuple[tuple[NDArray[np.float64] | None, tuple[str, Any] | None], ...],
    ) -> list[NDArray[np.float64] | None]:
        """q, F_H, F_T as checked, or None when reported (wrong shape, NaN / Inf)."""
        vals: list[NDArray[np.float64] | None] = [None, None, None]
        bad = (CheckFlag.Q_BAD, CheckFlag.F_H_BAD, CheckFlag.F_T_BAD)
        for k, signal in enumerate(("q", "F_H", "F_T")):
            x, err = inputs[k]
            if err is not None:
                self._faults.bad(signal, err[0], None, err[1])
            elif code & bad[k] and x is not None:
                i = int(self._S[0]["checks"][f"{signal}_bad"])
                self._faults.bad(signal, "non-finite element", i, float(x[i]))
            else:
                vals[k] = x
        return vals

    def _distances(self, distances: Any) -> NDArray[np.float64] | None:
        """A private validated float copy of ``distances``; None after reporting it."""
        try:
            arr = np.array(distances, dtype=np.float64)
        except (TypeError, ValueError):
            self._faults.bad("distances", "cannot convert to a float array", None, repr(type(distances).__name__))
            return None
        n = self._n_structures
        if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
            self._faults.bad("distances", f"expected shape ({n if n is not None else 'n'},)", None, arr.shape)
            return None
        i = first_nonfinite(arr)
        if i >= 0:
            self._faults.bad("distances", "non-finite element", i, float(arr[i]))
            return None
        return arr

    def _decide(
        self,
        t: float,
        code: int,
        vals: list[NDArray[np.float64] | None],
        dist: NDArray[np.float64] | None,
        force_norm: float,
        hold_reason: str,
    ) -> TickCheck:
        """The tick's :class:`TickCheck`: proceed, or why not."""
        qv, fh, ft = vals
        hold = bool(code & CheckFlag.HOLD)
        fault = self.latch.fault
        if fault is not None:
            why = f"fault latched: {fault.signal}: {fault.reason}"
            return TickCheck(t, False, qv, fh, ft, dist, force_norm, None, None, hold, fault, why)
        if self._state != "engaged":
            return TickCheck(t, False, qv, fh, ft, dist, force_norm, None, None, hold, None, "not engaged")
        if hold:
            return TickCheck(t, False, qv, fh, ft, dist, force_norm, None, None, True, None, hold_reason)
        if qv is None or not code & CheckFlag.WINDOW:  # unreachable: an invalid q latches a fault
            return TickCheck(t, False, qv, fh, ft, dist, force_norm, None, None, hold, None, "q invalid")
        window = self._window
        return TickCheck(t, True, qv, fh, ft, dist, force_norm, window[0], window[1], False, None, "")

    def finish(
        self,
        dq_des: ArrayLike | None = None,
        J: ArrayLike | None = None,
        *,
        sigma: float | None = None,
    ) -> TickOutcome:
        """Limit the admittance command of the checked tick (or produce the stop command).

        On a proceeding tick the limiting is one compiled call
        (:func:`forcectl.safety.command.finish_tick`: NaN checks of J and
        dq_des, the limiter, the ring-buffer row).

        Args:
            dq_des: The admittance solution (nv,) [unit/s]; None on a stopping tick.
            J: Tool-tip Jacobian (6, nv) or its linear rows (3, nv) [m/unit],
                at the checked q; required when the tick proceeds.
            sigma: The gain used (validated: finite and > 0 when given).

        Returns:
            The command to send and the safety state.
        """
        chk = self._chk
        if chk is None:
            raise ConfigError("tick", None, "finish() without check(): call check() first on every tick")
        self._chk = None
        Ja = None
        if J is not None:
            Ja = _asarray(J, _F64)
            if Ja.shape not in self._shapes_J:
                nv = self._nv
                self._faults.bad("J", f"expected shape (6, {nv}) or (3, {nv})", None, Ja.shape)
                Ja = None
        if chk.proceed and dq_des is not None and Ja is not None and not self.latch.latched:
            d = _asarray(dq_des, _F64)
            if d.shape == self._shape_q and (sigma is None or (_isfinite(sigma) and sigma > 0)):
                res = self._finish.limited(chk.t, d, Ja, math.nan if sigma is None else float(sigma))
                if type(res) is TickOutcome:
                    return res
                if res == DQ_NOT_FINITE:
                    why = "non-finite or wrong-shape solution"
                    return self._finish.solver_stop(chk, Ja[:3], why, "solver output", sigma)
        return self._finish_otherwise(chk, dq_des, Ja, sigma)

    def finish_kernel_args(self) -> tuple[NDArray[Any], NDArray[Any], int] | None:
        """``(S, ring, head)`` for a compiled caller that limits the checked tick itself; None unless it proceeds.

        ``flags = command.finish_tick(dq_des, J, out, S, ring, head, sigma)`` is
        :meth:`finish`'s limiting part (finite dq_des and J, sigma > 0); then
        :meth:`finished` when ``flags >= 0``, else :meth:`finish` (nothing changed).
        """
        chk = self._chk
        if chk is None or not chk.proceed or self.latch.latched:
            return None
        return self._S, self.latch.ring, self.latch.head

    def finished(self, out: NDArray[np.float64], flags: int) -> TickOutcome:
        """The outcome of the checked tick limited into ``out`` (nv,) [unit/s] with ``flags`` >= 0 by ``finish_tick``."""
        chk = self._chk
        if chk is None or not chk.proceed or flags < 0:
            raise ConfigError("tick", flags, "finished() needs a proceeding checked tick and finish_tick's flags >= 0")
        self._chk = None
        return self._finish.limited_outcome(chk.t, out, flags)

    def _finish_otherwise(
        self, chk: TickCheck, dq_des: Any, Ja: NDArray[np.float64] | None, sigma: float | None
    ) -> TickOutcome:
        """:meth:`finish` of a tick that stops (or whose J, sigma or solution is bad), in the order of the checks."""
        finish = self._finish
        if Ja is not None:
            i = first_nonfinite_2d(Ja)
            if i >= 0:
                self._faults.bad("J", "non-finite element", i, float(Ja.ravel()[i]))
                Ja = None
        J_lin = None if Ja is None else Ja[:3]
        if not chk.proceed or dq_des is None or self.latch.latched:
            return finish.stop(chk, J_lin, None, sigma, chk.reason or "stop")
        if Ja is None:
            self._faults.bad("J", "the Jacobian is required to enforce the tool-tip speed cap", None, None)
            return finish.stop(chk, None, None, sigma, "no Jacobian")
        if not _valid_sigma(sigma):
            self._faults.bad("sigma", "gain must be finite and > 0", None, sigma)
            return finish.stop(chk, J_lin, None, sigma, "invalid sigma")
        return finish.solver_stop(chk, J_lin, "non-finite or wrong-shape solution", "solver output", sigma)

    def recovery_allowed(self) -> bool:
        """True when the checked tick may carry a fault-recovery command (:mod:`forcectl.safety.recovery`).

        That is: a fault is latched, the loop is engaged, this tick's q, F_H and
        F_T are valid, every sensor is fresh, and no cause other than |F_T| above
        the hard limit is present (a sensor error, stale data, a bad joint
        reading or an out-of-range force never allow motion).
        """
        chk = self._chk
        return (
            chk is not None
            and self.latch.latched
            and self._state == "engaged"
            and chk.q is not None
            and chk.F_H is not None
            and chk.F_T is not None
            and not chk.hold
            and all(key == "F_T_limit" for key in self._faults.causes)
        )

    def finish_recovery(self, dq_des: ArrayLike, J: ArrayLike) -> TickOutcome:
        """Finish a faulted tick with a recovery command instead of the stop (see :meth:`recovery_allowed`).

        The command goes through the same limiter as every command (velocity
        caps, braking before the position limits, acceleration from the previous
        command, tool-tip speed cap); the fault stays latched and the drill
        disabled. When recovery is not allowed on this tick, this is the stop.

        Args:
            dq_des: The recovery command (nv,) [unit/s].
            J: Tool-tip Jacobian (6, nv) or (3, nv) at the checked q [m/unit].
        """
        chk = self._chk
        if chk is None:
            raise ConfigError("tick", None, "finish_recovery() without check(): call check() first on every tick")
        Ja = np.asarray(J, dtype=np.float64)
        d = np.asarray(dq_des, dtype=np.float64)
        if (
            not self.recovery_allowed()
            or chk.q is None
            or Ja.ndim != 2
            or Ja.shape[1] != self._nv
            or Ja.shape[0] not in (3, 6)
            or first_nonfinite_2d(Ja) >= 0
            or d.shape != (self._nv,)
            or first_nonfinite(d) >= 0
        ):
            return self.finish(None, None)
        self._chk = None
        return self._finish.recovery(chk, d, Ja)

    def solver_failed(
        self, error: SolverError | str, J: ArrayLike | None = None, *, sigma: float | None = None
    ) -> TickOutcome:
        """Finish a checked tick whose QP failed: stop this tick, report the constraint set.

        ``debounce_ticks`` failures in a row latch a fault (signal "solver").
        """
        chk = self._chk
        if chk is None:
            raise ConfigError("tick", None, "solver_failed() without check()")
        self._chk = None
        J_lin = None
        if J is not None:
            Ja = np.asarray(J, dtype=np.float64)
            if Ja.ndim == 2 and Ja.shape[1] == self._nv and first_nonfinite_2d(Ja) < 0:
                J_lin = Ja[:3]
        if isinstance(error, SolverError):
            what, cset = f"backend {error.backend!r} status {error.status!r}", error.constraint_set
        else:
            what, cset = str(error), "joint bounds"
        return self._finish.solver_stop(chk, J_lin, what, cset, sigma)
