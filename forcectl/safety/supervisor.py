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
from ._numeric import first_nonfinite, first_nonfinite_2d
from .checking import TickChecking
from .command import DQ_NOT_FINITE, CommandFinish, TickOutcome
from .deadline import Clock, DeadlineMonitor
from .engagement import Engagement, SafetyState
from .force_monitor import init_force_monitor
from .latch import FaultLatch
from .limiter import CommandLimiter
from .params import SafetyLimits, SafetyParams
from .reports import TickFaults
from .sensors import SensorTable
from .tick import TickCheck, init_checks, tick_state_dtype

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


_asarray = np.asarray
_F64 = np.float64
_isfinite = math.isfinite


def _valid_sigma(sigma: float | None) -> bool:
    return sigma is None or (math.isfinite(sigma) and sigma > 0)


class SafetySupervisor(Engagement, TickChecking):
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
        #: what tick_kernel_args() began, for checked(): (t, arrays, given, extra, refused)
        self._pending: tuple[Any, ...] | None = None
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

    # -- the finish ----------------------------------------------------------------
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

    def finished_tick(self, code: int, out: NDArray[np.float64], flags: int) -> tuple[float, str]:
        """:meth:`checked` then :meth:`finished` of a tick checked and limited in its caller's one compiled call.

        For the caller of :meth:`tick_kernel_args` whose compiled call ran
        ``check_tick`` (check ``code``), found that the tick proceeds
        unreported (:func:`~forcectl.safety.tick.proceeds_unreported`) and
        limited the command into ``out`` with ``finish_tick`` (``flags`` >= 0).
        The safety state moves on as with :meth:`checked` and :meth:`finished`;
        the tick's :class:`TickCheck` and :class:`TickOutcome` (the common
        tick's: proceeding, nothing reported, not stopped, drill enabled) are
        not built.

        Returns:
            ``(t, report)``: the tick time [s] as checked and the outcome's report.

        Raises:
            ConfigError: no :meth:`tick_kernel_args` before it on this tick, a
                ``code`` that does not proceed unreported, or ``flags`` < 0;
                nothing has changed (call :meth:`checked`).
        """
        t_f = self._take_unreported(int(code)) if flags >= 0 else None
        if t_f is None:
            raise ConfigError(
                "tick",
                (code, flags),
                "finished_tick() needs tick_kernel_args(), a check code that proceeds "
                "unreported and finish_tick's flags >= 0",
            )
        return t_f, self._finish.limited_report(out, flags)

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
