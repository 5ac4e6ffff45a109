"""The supervisor's tick check: the Python part around its compiled call, :func:`~forcectl.safety.tick.check_tick`.

:class:`TickChecking` is the part of :class:`~forcectl.safety.SafetySupervisor`
that validates a tick's inputs (:meth:`~TickChecking.check`): the tick's time,
the sensor samples (:class:`~forcectl.safety.sensors.SensorTable`), q, F_H and
F_T as float64 arrays of their shapes, then one compiled call, then the
decision (the common tick builds its :class:`~forcectl.safety.tick.TickCheck`
at once; findings take the reporting path, in the order of the checks). A
compiled caller that runs the check's kernel itself (the controller's whole
tick, :func:`forcectl.tick_kernel.checked_tick`) calls the same two parts
around it: :meth:`~TickChecking.tick_kernel_args`, then
:meth:`~TickChecking.checked`. It works on the supervisor's own state, set up
by the supervisor's constructor.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConfigError
from ._numeric import first_nonfinite, vector_or_reason
from .engagement import SafetyState
from .latch import FaultLatch
from .params import SafetyLimits, SafetyParams
from .reports import TickFaults
from .sensors import SampleInput, SensorTable
from .tick import (
    ALL_INPUTS,
    NEEDS_REPORT,
    REPORTED,
    CheckFlag,
    InputBit,
    TickCheck,
    check_tick,
    report_findings,
)

__all__ = ["TickChecking"]

_SHAPE6, _SHAPE3 = (6,), (3,)
# the flags as plain ints: an enum member's lookup costs a tick more than the test it is used in
_WINDOW = int(CheckFlag.WINDOW)
_ALL_INPUTS = int(ALL_INPUTS)
_NO_GIVEN: list[Any] = []  # no samples (never appended to)
_Arrays = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
_asarray = np.asarray
_F64 = np.float64
_isfinite = math.isfinite


class TickChecking:
    """The tick check of a supervisor (see the module docstring)."""

    params: SafetyParams
    limits: SafetyLimits
    latch: FaultLatch
    _nv: int
    _n_structures: int | None
    _S: NDArray[Any]
    _faults: TickFaults
    _sensors: SensorTable
    _spare: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    _window: tuple[NDArray[np.float64], NDArray[np.float64]]
    _shape_q: tuple[int]
    _state: SafetyState
    _t_prev: float | None
    _chk: TickCheck | None
    _pending: tuple[Any, ...] | None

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
        arrays = self._arrays(q, F_H, F_T)
        t_f, given, kernel_samples, refused, extra, want = self._begin_check(t, samples)
        if arrays is None:  # one of them is bad: each converted (or reported) on its own
            return self._check_bad_inputs(t_f, (q, F_H, F_T), given, kernel_samples, refused, extra, distances)
        qa, fa, ta = arrays
        code, force_norm = check_tick(
            t_f, (qa, fa, ta, _ALL_INPUTS, want), kernel_samples, self._S, self._sensors.table, self._window
        )
        return self._checked(t_f, arrays, code, force_norm, given, extra, refused, distances)

    def tick_kernel_args(
        self, t: float, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike, *, samples: Any = None
    ) -> tuple[tuple[Any, ...], tuple[NDArray[Any], int], bool] | None:
        """The first part of :meth:`check`, for a compiled caller that runs the check's kernel itself.

        ``(check, finish, go_on)``: ``check_tick(*check)`` is the check's
        compiled call (:func:`forcectl.safety.tick.check_tick`, ``check`` =
        ``(t, (q, F_H, F_T, valid, want_window), samples, S, sensors,
        window)``); then :meth:`checked` with its result is the rest of
        :meth:`check` and returns the same :class:`TickCheck`. Where
        ``go_on`` holds and the check's code passes
        :func:`~forcectl.safety.tick.proceeds_unreported` (the common tick),
        the caller may limit its command in the same compiled call:
        ``finish_tick(dq_des, J, out, S, *finish, sigma)`` (``finish`` =
        ``(ring, head)``), then :meth:`checked` and :meth:`finished`. The
        controller's whole tick (:func:`forcectl.tick_kernel.checked_tick`) does so.

        Args:
            t: Tick time [s], as for :meth:`check`.
            q: Measured joint positions (nv,) [unit].
            F_H: Hand wrench (6,) [N, N*m].
            F_T: Tool-tissue force (3,) [N].
            samples: Sensor samples of this tick, or None (as for :meth:`check`; no distances here).

        Returns:
            The arguments, or None when q, F_H or F_T is not a float64 array of
            its shape: nothing has changed, call :meth:`check`.
        """
        arrays = self._arrays(q, F_H, F_T)
        if arrays is None:
            return None
        t_f, given, kernel_samples, refused, extra, want = self._begin_check(t, samples)
        self._pending = (t_f, arrays, given, extra, refused)
        qa, fa, ta = arrays
        check = (t_f, (qa, fa, ta, _ALL_INPUTS, want), kernel_samples, self._S, self._sensors.table, self._window)
        latch = self.latch
        return check, (latch.ring, latch.head), not (refused or extra)

    def checked(self, code: int, force_norm: float) -> TickCheck:
        """The rest of :meth:`check` after the caller's ``check_tick(*check)`` of :meth:`tick_kernel_args`.

        Args:
            code: The kernel's :class:`~forcectl.safety.tick.CheckFlag` bits.
            force_norm: Its |F_T| [N].

        Raises:
            ConfigError: no :meth:`tick_kernel_args` before it on this tick.
        """
        pending = self._pending
        if pending is None:
            raise ConfigError("tick", None, "checked() without tick_kernel_args(): call it first on the tick")
        self._pending = None
        t_f, arrays, given, extra, refused = pending
        return self._checked(t_f, arrays, int(code), float(force_norm), given, extra, refused, None)

    def _take_unreported(self, code: int) -> float | None:
        """The pending tick's time [s] when its check ``code`` proceeds with nothing to report, else None.

        The second part of :meth:`check` for a tick whose caller went on in
        the check's compiled call (see :meth:`tick_kernel_args`): the tick's
        :class:`TickCheck` would be the common one (proceeding, the window
        given, nothing reported), so it is not built. Nothing is taken (the
        pending tick stays for :meth:`checked`) when this does not hold.
        """
        pending = self._pending
        if pending is None:
            return None
        t_f, _arrays, _given, extra, refused = pending
        if code & NEEDS_REPORT or not code & _WINDOW or refused or extra:
            return None
        self._pending = None
        self._chk = None
        return t_f

    def _arrays(self, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike) -> _Arrays | None:
        """q, F_H, F_T as float64 arrays of their shapes (the caller's own when they are such), or None."""
        try:
            qa = _asarray(q, _F64)
            fa = _asarray(F_H, _F64)
            ta = _asarray(F_T, _F64)
        except (TypeError, ValueError):
            return None
        if qa.shape == self._shape_q and fa.shape == _SHAPE6 and ta.shape == _SHAPE3:
            return qa, fa, ta
        return None

    def _begin_check(self, t: float, samples: Any) -> tuple[float, list[SampleInput], Any, bool, list[int], bool]:
        """The check's start: the tick's faults begun, its time taken (or reported), the samples read.

        Returns ``(t, given, kernel_samples, refused, extra, want_window)`` (see
        :meth:`SensorTable.inputs <forcectl.safety.sensors.SensorTable.inputs>`;
        nothing of them without samples), ``want_window``: whether the tick
        may proceed as far as the supervisor knows after reading the samples
        (engaged, no fault latched).
        """
        self._pending = None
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
            return t_f, _NO_GIVEN, None, False, _NO_GIVEN, self._state == "engaged" and not self.latch.latched
        given, kernel_samples, refused, extra = self._sensors.inputs(t_f, samples, faults)
        return t_f, given, kernel_samples, refused, extra, self._state == "engaged" and not self.latch.latched

    def _checked(
        self,
        t_f: float,
        arrays: _Arrays,
        code: int,
        force_norm: float,
        given: list[SampleInput],
        extra: list[int],
        refused: bool,
        distances: Any,
    ) -> TickCheck:
        """The check's decision after its compiled call: the tick's :class:`TickCheck` (reported where needed)."""
        qa, fa, ta = arrays
        window = self._window
        if code & NEEDS_REPORT or refused or extra:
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
