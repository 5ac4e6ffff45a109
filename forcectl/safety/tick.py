"""The check of a tick: every input validated in one compiled call before the admittance runs.

:func:`check_tick` takes the tick's q, F_H, F_T and up to two sensor samples
and, in the order a report needs them:

1. the samples (:func:`~forcectl.safety.sensors.tick_sample`: timestamp,
   status word, NaN/Inf, saturation, watchdog) and the freshness of every
   sensor (:func:`~forcectl.safety.sensors.observe_unseen`);
2. NaN / Inf in q, F_H, F_T (a finite one is copied out and into the
   command record for the ring);
3. the debounced plausibility checks (joint limits + tolerance, |F_H| force
   and torque, |F_T|) and the sustained hard force limit
   (:func:`~forcectl.safety.force_monitor.force_update`);
4. the command window for the QP (:func:`~forcectl.safety.limiter.window`),
   when the tick may proceed.

It returns :class:`CheckFlag` bits; the indices and norms behind them are in
the ``checks`` record (:data:`TICK_CHECKS`), which :func:`report_findings`
turns into fault reports (the rare path).

State: the supervisor's tick record (:func:`tick_state_dtype`), one
1-element array whose fields are the records of the concepts a tick uses:
``checks`` (:data:`TICK_CHECKS`, here), ``force``
(:data:`~forcectl.safety.force_monitor.FORCE_MONITOR`), ``limits``
(:func:`~forcectl.safety.limiter.limits_dtype`) and ``command``
(:func:`~forcectl.safety.command.command_dtype`).
"""

from __future__ import annotations

import functools
import math
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..errors import SafetyFault
from ._numeric import first_nonfinite, hypot3
from .command import command_dtype
from .force_monitor import FORCE_MONITOR, force_update
from .limiter import limits_dtype
from .limiter import window as window_of
from .params import SafetyLimits, SafetyParams
from .reports import TickFaults
from .sensors import PROBLEM_BITS, SENSOR, TickSampleArgs, observe_unseen, tick_sample

__all__ = [
    "TICK_CHECKS",
    "CheckFlag",
    "InputBit",
    "TickCheck",
    "TickInputs",
    "TickSamples",
    "NEEDS_REPORT",
    "check_tick",
    "proceeds_unreported",
    "report_findings",
    "tick_state_dtype",
]

#: The tick check's own record: thresholds, debounce counters, and what the last check found.
TICK_CHECKS = np.dtype(
    [
        ("hand_force_N", np.float64),  # plausible |F_H force| [N]
        ("hand_torque_Nm", np.float64),  # plausible |F_H torque| [N*m]
        ("tissue_force_N", np.float64),  # plausible |F_T| [N]
        ("joint_tolerance", np.float64),  # allowed excursion beyond the position limits [unit]
        ("debounce_ticks", np.int64),  # consecutive ticks over a range that trip
        ("over_q", np.int64),  # consecutive ticks with q outside its limits
        ("over_hand_force", np.int64),  # ... |F_H force| over its range
        ("over_hand_torque", np.int64),  # ... |F_H torque| over its range
        ("over_tissue", np.int64),  # ... |F_T| over its range
        ("error_mask", np.int64),  # status bits that make a sample invalid
        ("saturation_mask", np.int64),  # status bits meaning saturation
        ("q_bad", np.int64),  # found: first non-finite element of q
        ("F_H_bad", np.int64),  # ... of F_H
        ("F_T_bad", np.int64),  # ... of F_T
        ("q_out", np.int64),  # ... first joint outside its limits
        ("hand_force", np.float64),  # ... |F_H force| [N]
        ("hand_torque", np.float64),  # ... |F_H torque| [N*m]
        ("sample_code", np.int64, (2,)),  # ... the two samples' codes (forcectl.safety.sensors)
    ],
    align=True,
)


@functools.cache
def tick_state_dtype(nv: int) -> np.dtype[Any]:
    """The supervisor's tick record for ``nv`` joints (the same dtype object for the same nv)."""
    return np.dtype(
        [
            ("checks", TICK_CHECKS),
            ("force", FORCE_MONITOR),
            ("limits", limits_dtype(nv)),
            ("command", command_dtype(nv)),
        ],
        align=True,
    )


class CheckFlag(IntEnum):
    """What :func:`check_tick` found (bits of its result)."""

    Q_BAD = 1  # q has a NaN / Inf (index: checks.q_bad)
    F_H_BAD = 2  # F_H has a NaN / Inf
    F_T_BAD = 4  # F_T has a NaN / Inf
    Q_OVER = 8  # q outside its limits + tolerance (joint: checks.q_out)
    Q_TRIP = 16  # ... for debounce_ticks in a row
    HAND_FORCE_OVER = 32  # |F_H force| beyond its plausible range
    HAND_FORCE_TRIP = 64
    HAND_TORQUE_OVER = 128  # |F_H torque| beyond its plausible range
    HAND_TORQUE_TRIP = 256
    TISSUE_OVER = 512  # |F_T| beyond its plausible range
    TISSUE_TRIP = 1024
    FORCE_LIMIT_TRIP = 2048  # |F_T| above the hard limit for longer than the sustain time
    FORCE_ABOVE_LIMIT = 4096  # |F_T| above the hard limit on this tick
    SAMPLE = 8192  # a sample has a problem (its code: checks.sample_code)
    NOT_FRESH = 16384  # some sensor is not fresh
    HOLD = 32768  # some sensor is stale: hold
    WINDOW = 65536  # the command window was computed (the tick may proceed)


class InputBit(IntEnum):
    """Which of q, F_H, F_T a tick hands :func:`check_tick` (bits of ``valid``)."""

    Q = 1
    F_H = 2
    F_T = 4


ALL_INPUTS = InputBit.Q | InputBit.F_H | InputBit.F_T

#: What :func:`check_tick` takes as the tick's inputs: (q (nv,) [unit], F_H (6,) [N, N*m],
#: F_T (3,) [N], the :class:`InputBit` bits of the valid ones, the tick may proceed).
TickInputs = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int, bool]
#: ... and as its samples: (sample0, wrench0, sample1, wrench1, rows seen, check freshness);
#: each sample a :data:`~forcectl.safety.sensors.SampleArgs` (made by :meth:`SensorTable.inputs
#: <forcectl.safety.sensors.SensorTable.inputs>`).
TickSamples = TickSampleArgs
#: findings that latch a fault: the window is not computed on such a tick
_FAULTS = (
    CheckFlag.Q_BAD
    | CheckFlag.F_H_BAD
    | CheckFlag.F_T_BAD
    | CheckFlag.Q_TRIP
    | CheckFlag.HAND_FORCE_TRIP
    | CheckFlag.HAND_TORQUE_TRIP
    | CheckFlag.TISSUE_TRIP
    | CheckFlag.FORCE_LIMIT_TRIP
    | CheckFlag.SAMPLE
)
#: findings the Python side reports (besides the samples and freshness)
REPORTED = CheckFlag.SAMPLE - 1
#: findings that take the supervisor's reporting path (the rare ticks): reported ones, samples, freshness
NEEDS_REPORT = int(REPORTED | CheckFlag.SAMPLE | CheckFlag.NOT_FRESH)
_WINDOW = int(CheckFlag.WINDOW)


class TickCheck(NamedTuple):
    """Result of :meth:`SafetySupervisor.check`.

    Attributes:
        t: Tick time [s].
        proceed: Inputs valid, engaged, not faulted, data fresh: compute the admittance.
        q, F_H, F_T: The validated inputs (None when invalid): float64 arrays of
            their shapes as checked (the caller's own arrays when they were
            such; the supervisor keeps its own copy for the command).
        distances: The validated distances, a private copy (None when invalid or not given).
        force_norm: |F_T| [N] (nan when F_T is invalid).
        dq_lower, dq_upper: The per-joint command window for the QP (None unless
            proceeding): the supervisor's window arrays, overwritten by the next
            check (copy them to keep them; the supervisor limits with its own copy).
        hold: A sensor is stale: zero admittance velocity this tick (not latched).
        fault: The latched fault, if any.
        reason: Why not proceeding ("" when proceeding).
    """

    t: float
    proceed: bool
    q: NDArray[np.float64] | None
    F_H: NDArray[np.float64] | None
    F_T: NDArray[np.float64] | None
    distances: NDArray[np.float64] | None
    force_norm: float
    dq_lower: NDArray[np.float64] | None
    dq_upper: NDArray[np.float64] | None
    hold: bool
    fault: SafetyFault | None
    reason: str


def init_checks(ck: Any, p: SafetyParams, error_mask: int, saturation_mask: int) -> None:
    """Set the ``checks`` record ``ck`` up from the parameters (no counts, no findings)."""
    ck["hand_force_N"] = p.hand_force_range
    ck["hand_torque_Nm"] = p.hand_torque_range
    ck["tissue_force_N"] = p.tissue_force_range
    ck["joint_tolerance"] = p.joint_limit_tolerance
    ck["debounce_ticks"] = p.debounce_ticks
    ck["error_mask"] = error_mask
    ck["saturation_mask"] = saturation_mask
    clear_counts(ck)


def clear_counts(ck: Any) -> None:
    """Forget the debounce counts of ``ck`` (engage, reset)."""
    for name in ("over_q", "over_hand_force", "over_hand_torque", "over_tissue"):
        ck[name] = 0


@njit
def _debounce(count: int, ticks: int, over: bool, over_bit: int, trip_bit: int) -> tuple[int, int]:
    """(the new count of consecutive ticks over, the bits): over, and tripped once the count reaches ``ticks``."""
    if not over:
        return 0, 0
    count += 1
    return count, over_bit | (trip_bit if count >= ticks else 0)


@njit
def _keep(src: NDArray[np.float64], keep: NDArray[np.float64]) -> None:
    for i in range(src.shape[0]):
        keep[i] = src[i]


@njit
def _one_sample(
    ck: Any, sensors: Any, t: float, k: int, sample: tuple[int, int, int, bool, float, int], wrench: NDArray[np.float64]
) -> int:
    slot, kind, seq, has_ts, ts, status = sample
    c = tick_sample(sensors[slot], kind, wrench, t, seq, has_ts, ts, status, ck["error_mask"], ck["saturation_mask"])
    ck["sample_code"][k] = c
    return c


@njit
def _samples(ck: Any, sensors: Any, t: float, samples: Any) -> int:
    """Step 1 of :func:`check_tick`: the two samples, then the freshness of every sensor (None: neither)."""
    if samples is None:
        return 0
    sample0, wrench0, sample1, wrench1, seen, freshness = samples
    code = 0
    if sample0[0] >= 0:
        c = _one_sample(ck, sensors, t, 0, sample0, wrench0)
        seen |= 1 << sample0[0]
        if c & PROBLEM_BITS:
            code |= CheckFlag.SAMPLE
    if sample1[0] >= 0:
        c = _one_sample(ck, sensors, t, 1, sample1, wrench1)
        seen |= 1 << sample1[0]
        if c & PROBLEM_BITS:
            code |= CheckFlag.SAMPLE
    if freshness:
        fresh, stale = observe_unseen(sensors, t, seen)
        if not fresh:
            code |= CheckFlag.NOT_FRESH
        if stale:
            code |= CheckFlag.HOLD
    return code


@njit
def _ranges(s: Any, t: float, valid: int, code: int) -> tuple[int, float]:
    """Step 3 of :func:`check_tick` on the inputs found finite (``valid`` bits)."""
    ck, cmd, L = s["checks"], s["command"], s["limits"]
    n = ck["debounce_ticks"]
    if valid & InputBit.Q:
        out = -1
        qc, lo, hi, tol = cmd["q"], L["q_lower"], L["q_upper"], ck["joint_tolerance"]
        for j in range(qc.shape[0]):
            v = qc[j]
            if v < lo[j] - tol or v > hi[j] + tol:
                out = j
                break
        if out >= 0:
            ck["q_out"] = out
        ck["over_q"], bits = _debounce(ck["over_q"], n, out >= 0, CheckFlag.Q_OVER, CheckFlag.Q_TRIP)
        code |= bits
    if valid & InputBit.F_H:
        fh = cmd["F_H"]
        f = hypot3(fh[0], fh[1], fh[2])
        m = hypot3(fh[3], fh[4], fh[5])
        ck["hand_force"] = f
        ck["hand_torque"] = m
        over = f > ck["hand_force_N"]
        ck["over_hand_force"], bits = _debounce(
            ck["over_hand_force"], n, over, CheckFlag.HAND_FORCE_OVER, CheckFlag.HAND_FORCE_TRIP
        )
        code |= bits
        over = m > ck["hand_torque_Nm"]
        ck["over_hand_torque"], bits = _debounce(
            ck["over_hand_torque"], n, over, CheckFlag.HAND_TORQUE_OVER, CheckFlag.HAND_TORQUE_TRIP
        )
        code |= bits
    force_norm = math.nan
    if valid & InputBit.F_T:
        ft = cmd["F_T"]
        force_norm = hypot3(ft[0], ft[1], ft[2])
        over = force_norm > ck["tissue_force_N"]
        ck["over_tissue"], bits = _debounce(ck["over_tissue"], n, over, CheckFlag.TISSUE_OVER, CheckFlag.TISSUE_TRIP)
        code |= bits
        if force_update(s["force"], t, force_norm):
            code |= CheckFlag.FORCE_LIMIT_TRIP
        if s["force"]["active"]:
            code |= CheckFlag.FORCE_ABOVE_LIMIT
    return code, force_norm


@njit
def check_tick(t: float, inputs: Any, samples: Any, S: Any, sensors: Any, window: Any) -> tuple[int, float]:
    """The numeric part of ``SafetySupervisor.check`` (see the module docstring).

    Args:
        t: Tick time [s] (finite).
        inputs: The tick's inputs, a :data:`TickInputs` tuple ``(q, F_H, F_T,
            valid, want_window)``: joint positions float64 (nv,) [unit], hand
            wrench (6,) [N, N*m], tissue force (3,) [N] (each read only when
            ``valid``, the :class:`InputBit` bits of the inputs of the right
            shape, has its bit), and whether the tick may proceed as far as the
            caller knows (engaged, no fault latched).
        samples: None when the tick has no sensor information (no sample
            and no freshness checked), else its sensor samples, a :data:`TickSamples` tuple
            ``(sample0, wrench0, sample1, wrench1, seen, freshness)``: each
            sample a :data:`~forcectl.safety.sensors.SampleArgs` (row -1:
            none) with its (6,) reading [N, N*m]; ``seen`` the bits of the rows
            whose samples the caller checked already (more than two samples);
            ``freshness``: check every sensor's freshness (the tick has sensor
            information).
        S: The supervisor's tick record (1-element :func:`tick_state_dtype` array);
            the finite inputs are kept in its ``command`` record.
        sensors: The sensor table: the bytes of its :data:`~forcectl.safety.sensors.SENSOR`
            rows (:attr:`~forcectl.safety.sensors.SensorTable.table`).
        window: ``(lower, upper)`` float64 (nv,) arrays that receive the command
            window [unit/s] when it is computed.

    Returns:
        (:class:`CheckFlag` bits, |F_T| [N] or nan).
    """
    q, F_H, F_T, valid, want_window = inputs
    s = S[0]
    ck, cmd = s["checks"], s["command"]
    code = _samples(ck, sensors.view(SENSOR), t, samples)
    cmd["t"] = t
    ok = 0
    if valid & InputBit.Q:
        i = first_nonfinite(q)
        if i >= 0:
            code |= CheckFlag.Q_BAD
            ck["q_bad"] = i
        else:
            ok |= InputBit.Q
            _keep(q, cmd["q"])
    if valid & InputBit.F_H:
        i = first_nonfinite(F_H)
        if i >= 0:
            code |= CheckFlag.F_H_BAD
            ck["F_H_bad"] = i
        else:
            ok |= InputBit.F_H
            _keep(F_H, cmd["F_H"])
    if valid & InputBit.F_T:
        i = first_nonfinite(F_T)
        if i >= 0:
            code |= CheckFlag.F_T_BAD
            ck["F_T_bad"] = i
        else:
            ok |= InputBit.F_T
            _keep(F_T, cmd["F_T"])
    code, force_norm = _ranges(s, t, ok, code)
    if want_window and ok & InputBit.Q and not code & (_FAULTS | CheckFlag.HOLD):
        cmd["window_flags"] = window_of(s["limits"], cmd["q"], cmd["dq_prev"], cmd["lo"], cmd["hi"])
        code |= CheckFlag.WINDOW
        lo, hi = cmd["lo"], cmd["hi"]
        out_lo, out_hi = window
        for j in range(lo.shape[0]):
            out_lo[j] = lo[j]
            out_hi[j] = hi[j]
    return code, float(force_norm)  # float(): a Python float also when run uncompiled


@njit
def proceeds_unreported(code: int) -> bool:
    """Whether :func:`check_tick`'s ``code`` lets the tick proceed with nothing to report.

    That is the supervisor's common tick (engaged, no fault latched, every
    input finite and in range, every sensor fresh, the window computed):
    :meth:`SafetySupervisor.checked <forcectl.safety.SafetySupervisor.checked>`
    builds its :class:`TickCheck` without reporting anything. A compiled
    caller that ran :func:`check_tick` itself goes on with the tick's
    computation only when this holds (and the supervisor said the tick's
    samples need no Python, see
    :meth:`SafetySupervisor.tick_kernel_args <forcectl.safety.SafetySupervisor.tick_kernel_args>`).
    """
    return (code & NEEDS_REPORT) == 0 and (code & _WINDOW) != 0


def report_findings(
    code: int,
    force_norm: float,
    ck: Any,
    q: NDArray[np.float64],
    limits: SafetyLimits,
    p: SafetyParams,
    faults: TickFaults,
) -> None:
    """Report the debounced ranges and the force limit :func:`check_tick` found (its ``code``, ``ck``).

    ``q`` is the tick's validated q (read for the joint outside its limits).
    """
    if code & CheckFlag.Q_OVER:
        i = int(ck["q_out"])
        lim = (float(limits.q_lower[i]), float(limits.q_upper[i]))
        tripped = bool(code & CheckFlag.Q_TRIP)
        faults.over("q_range", "q", tripped, "outside the joint limits", i, float(q[i]), lim)
    if code & CheckFlag.HAND_FORCE_OVER:
        tripped = bool(code & CheckFlag.HAND_FORCE_TRIP)
        f = float(ck["hand_force"])
        faults.over("F_H_force", "F_H", tripped, "hand force beyond plausible range", None, f, p.hand_force_range)
    if code & CheckFlag.HAND_TORQUE_OVER:
        tripped = bool(code & CheckFlag.HAND_TORQUE_TRIP)
        m = float(ck["hand_torque"])
        faults.over("F_H_torque", "F_H", tripped, "hand torque beyond plausible range", None, m, p.hand_torque_range)
    if code & CheckFlag.TISSUE_OVER:
        tripped = bool(code & CheckFlag.TISSUE_TRIP)
        why = "tool-tissue force beyond plausible range"
        faults.over("F_T_range", "F_T", tripped, why, None, force_norm, p.tissue_force_range)
    if code & CheckFlag.FORCE_LIMIT_TRIP:
        why = f"|F_T| above the hard limit for more than {p.force_sustain_s * 1e3:.3g} ms"
        faults.trip("F_T", why, "F_T over the hard limit", value=force_norm, limit=p.force_limit)
    if code & CheckFlag.FORCE_ABOVE_LIMIT:
        faults.cause("F_T_limit", f"|F_T| = {force_norm:.3g} N above {p.force_limit} N")
