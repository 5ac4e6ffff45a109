"""The command of a tick: the limited admittance command, or the stop, and what is recorded of it.

After the check (:mod:`forcectl.safety.tick`) a tick ends in one of three ways:

- it proceeds: the admittance command is limited to the window of the check
  and the tool-tip cap by the compiled :func:`finish_tick`, which also writes
  the tick's ring row (:mod:`forcectl.safety.latch`);
- it stops (a fault, stale data, disengaged, a bad J / sigma / solution): the
  limiter's stop command (:meth:`~forcectl.safety.CommandLimiter.stop`),
  recorded with the reason;
- its QP failed: the stop, and ``debounce_ticks`` failures in a row latch a fault.

State: the :func:`command_dtype` record (the ``command`` field of the
supervisor's tick record): the previous command, the checked tick's window
and its validated inputs, written by the check kernel and read here.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..errors import SafetyFault
from ._numeric import first_nonfinite, first_nonfinite_2d
from .latch import FaultLatch, RowFlag, TickRecord
from .limiter import DESCRIPTIONS, REPORTS, CommandLimiter, LimitReport, limit
from .reports import TickFaults

__all__ = ["CommandFinish", "TickOutcome", "command_dtype", "finish_tick"]


@functools.cache
def command_dtype(nv: int) -> np.dtype[Any]:
    """The command record of a robot with ``nv`` joints (the same dtype object for the same nv)."""
    return np.dtype(
        [
            ("dq_prev", np.float64, (nv,)),  # the previous command dq(k-1) [unit/s]
            ("lo", np.float64, (nv,)),  # the checked tick's command window, lower [unit/s]
            ("hi", np.float64, (nv,)),  # ... upper [unit/s]
            ("window_flags", np.int64),  # its WindowFlag bits
            ("t", np.float64),  # the checked tick's time [s]
            ("q", np.float64, (nv,)),  # its validated joint positions [unit]
            ("F_H", np.float64, (6,)),  # its validated hand wrench [N, N*m]
            ("F_T", np.float64, (3,)),  # its validated tissue force [N]
        ],
        align=True,
    )


class TickOutcome(NamedTuple):
    """Result of :meth:`SafetySupervisor.finish`: the command to send.

    Attributes:
        t: Tick time [s].
        dq: Joint velocity command (read-only) [unit/s].
        stopped: This tick commanded a stop (fault, hold, disengaged, solver failure).
        hold: Stopped because a sensor is stale (not latched).
        fault: The latched fault, or None.
        drill_enabled: False in the FAULT state.
        report: "" or a description of what limited or stopped the tick.
        limits: What the command limiter changed (None on stopping ticks).
    """

    t: float
    dq: NDArray[np.float64]
    stopped: bool
    hold: bool
    fault: SafetyFault | None
    drill_enabled: bool
    report: str
    limits: LimitReport | None = None


#: finish_tick's results besides the LimitFlag bits
J_NOT_FINITE = -1
DQ_NOT_FINITE = -2


@njit
def finish_tick(
    dq_des: NDArray[np.float64],
    J: NDArray[np.float64],
    out: NDArray[np.float64],
    S: Any,
    ring: Any,
    head: int,
    sigma: float,
) -> int:
    """The limiting part of a proceeding tick, on the supervisor's tick record ``S[0]``.

    Checks J and dq_des for NaN / Inf (returns :data:`J_NOT_FINITE` /
    :data:`DQ_NOT_FINITE` then, nothing changed), limits dq_des to the
    checked tick's window and the tool-tip cap into ``out``, makes ``out``
    the previous command and writes the tick's row ``ring[head]`` (the caller
    then moves the ring on).

    Returns:
        The :class:`~forcectl.safety.limiter.LimitFlag` bits of the tick.
    """
    if first_nonfinite_2d(J) >= 0:
        return J_NOT_FINITE
    if first_nonfinite(dq_des) >= 0:
        return DQ_NOT_FINITE
    s = S[0]
    cmd = s["command"]
    flags = limit(s["limits"], dq_des, cmd["lo"], cmd["hi"], J, cmd["window_flags"], out)
    row = ring[head]
    row["t"] = cmd["t"]
    prev, q, r_q, r_des, r_dq = cmd["dq_prev"], cmd["q"], row["q"], row["dq_des"], row["dq"]
    for i in range(out.shape[0]):
        prev[i] = out[i]
        r_q[i] = q[i]
        r_des[i] = dq_des[i]
        r_dq[i] = out[i]
    fh, ft, r_fh, r_ft = cmd["F_H"], cmd["F_T"], row["F_H"], row["F_T"]
    for i in range(6):
        r_fh[i] = fh[i]
    for i in range(3):
        r_ft[i] = ft[i]
    row["sigma"] = sigma
    row["flags"] = RowFlag.Q | RowFlag.F_H | RowFlag.F_T | RowFlag.DQ_DES
    row["limit_flags"] = flags
    return flags


_empty = np.empty


def _num(x: float | None) -> float:
    return math.nan if x is None else float(x)


class CommandFinish:
    """The ways a tick ends (see the module docstring), for one supervisor.

    Args:
        S: The supervisor's tick record (1-element array; its ``command`` field is used).
        limiter: The supervisor's command limiter.
        latch: The fault latch (its ring records every tick).
        faults: The tick's fault reports.
        debounce_ticks: Solver failures in a row that latch a fault.
    """

    def __init__(
        self, S: NDArray[Any], limiter: CommandLimiter, latch: FaultLatch, faults: TickFaults, debounce_ticks: int
    ):
        self._S = S
        self._limiter = limiter
        self._latch = latch
        self._faults = faults
        self._debounce = debounce_ticks
        self._nv = limiter.limits.nv
        self._zero = np.zeros(self._nv)
        self._zero.setflags(write=False)
        #: Consecutive solver failures.
        self.solver_failures = 0

    @property
    def previous(self) -> NDArray[np.float64]:
        """The previous command dq(k-1) [unit/s] (a view of the tick record: copy to keep)."""
        return self._S[0]["command"]["dq_prev"]

    def limited(self, t: float, dq_des: NDArray[np.float64], J: NDArray[np.float64], sigma: float) -> TickOutcome | int:
        """The proceeding tick's command (finite float64 inputs of the right shapes), or finish_tick's error code."""
        out = _empty(self._nv)
        latch = self._latch
        f = finish_tick(dq_des, J, out, self._S, latch.ring, latch.head, sigma)
        if f < 0:
            return f
        return self.limited_outcome(t, out, f)

    def limited_outcome(self, t: float, out: NDArray[np.float64], flags: int) -> TickOutcome:
        """The outcome of a proceeding tick whose :func:`finish_tick` wrote ``out`` and returned ``flags`` >= 0.

        The ring moves on past the row the kernel wrote; ``out`` becomes read-only.
        """
        return TickOutcome(t, out, False, False, None, True, self.limited_report(out, flags), REPORTS[flags])

    def limited_report(self, out: NDArray[np.float64], flags: int) -> str:
        """What :meth:`limited_outcome` records of a proceeding tick, without its outcome: the report.

        The ring moves on past the row :func:`finish_tick` wrote; ``out``
        becomes read-only. Returns the outcome's ``report`` for ``flags`` >= 0.
        """
        self._latch.advance()
        self.solver_failures = 0
        if out.flags.writeable:  # the compiled tick's command is a view of its read-only outputs already
            out.setflags(write=False)
        return DESCRIPTIONS[flags]

    def stop(
        self,
        chk: Any,
        J_lin: NDArray[np.float64] | None,
        dq_des: NDArray[np.float64] | None,
        sigma: float | None,
        report: str,
    ) -> TickOutcome:
        """A stopping tick: the limiter's stop command from the previous one, recorded with ``report``."""
        prev = self.previous
        dq = self._limiter.stop(prev, chk.q, J_lin)
        prev[:] = dq
        if dq.any():
            dq.setflags(write=False)
            out = dq
        else:
            out = self._zero
        fault = self._latch.fault
        event = self._faults.event
        if event and event not in report:
            report = f"{event}; {report}"
        self._latch.record(TickRecord(chk.t, chk.q, chk.F_H, chk.F_T, dq_des, out, _num(sigma), True, report))
        return TickOutcome(chk.t, out, True, chk.hold and fault is None, fault, fault is None, report, None)

    def solver_stop(
        self, chk: Any, J_lin: NDArray[np.float64] | None, what: str, cset: str, sigma: float | None
    ) -> TickOutcome:
        """A tick whose QP failed (``what``, constraint set ``cset``): the stop; latched when debounced."""
        self.solver_failures += 1
        report = f"solver failed ({what}); constraint set: {cset}; zero velocity this tick"
        if self.solver_failures >= self._debounce:
            self._latch.trip(
                "solver",
                f"{self.solver_failures} consecutive solver failures ({what}); constraints: {cset}",
                value=what,
                limit=cset,
                t=chk.t,
            )
        return self.stop(chk, J_lin, None, sigma, report)

    def recovery(self, chk: Any, d: NDArray[np.float64], J: NDArray[np.float64]) -> TickOutcome:
        """A recovery tick's command (validated): limited like every command, the fault stays latched."""
        prev = self.previous
        out, rep = self._limiter.limit(d, chk.q, prev, J[:3])
        prev[:] = out
        out.setflags(write=False)
        report = "recovery: withdrawal only (fault latched, drill off)"
        self._latch.record(TickRecord(chk.t, chk.q, chk.F_H, chk.F_T, d, out, math.nan, False, report))
        return TickOutcome(chk.t, out, False, False, self._latch.fault, False, report, rep)
