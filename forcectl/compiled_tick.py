"""The controller's tick with a twin as compiled calls: the Python around :mod:`forcectl.tick_kernel`.

:class:`CompiledTick` is the part of
:class:`~forcectl.controller.SituationalAwareController` that runs a tick with
a digital twin and the ``"boxqp"`` solver as one compiled call: the safety
check and stages 5-9 (:func:`~forcectl.tick_kernel.checked_tick`), the
supervisor's check split around it; after a check that took Python's
reporting path, stages 5-9 alone (:func:`~forcectl.tick_kernel.fused_tick`).
After the call each concept builds its own result from what the kernel
wrote, and where the kernel stopped (:class:`~forcectl.tick_kernel.TickStatus`)
the stages' Python methods go on, so a tick's values are the ones the
controller computes stage by stage. It works on the controller's own parts,
set up by the controller's constructor.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ForceCtlError
from .gains import REGIMES, GainSchedule, Regime
from .tick_kernel import TickStatus, checked_tick, fused_tick

if TYPE_CHECKING:
    from .admittance import AdmittanceSolver, RobotModel
    from .admittance.fixtures import VirtualFixtures
    from .classifier import ClassifierResult
    from .safety import SafetySupervisor
    from .safety.supervisor import TickCheck
    from .tick_result import TickResult
    from .twin import DigitalTwin, TwinState

__all__ = ["CompiledTick", "force_part"]

_WRENCH = (6,)
_NO_FIXTURES = np.zeros(0, dtype=np.uint8)  # the fused tick's fixture records without fixtures


def force_part(F_T: ArrayLike) -> Any:
    """F_T as the safety check takes it: a float64 array, a 6-vector's force part; as given when not convertible."""
    try:
        ft: Any = np.asarray(F_T, dtype=np.float64)
    except (TypeError, ValueError):
        return F_T  # the safety check reports it
    return ft[:3] if ft.shape == _WRENCH else ft


class CompiledTick:
    """The compiled tick of a controller with a twin (see the module docstring)."""

    model: RobotModel
    twin: DigitalTwin | None
    schedule: GainSchedule
    solver: AdmittanceSolver
    fixtures: VirtualFixtures | None
    safety: SafetySupervisor
    dt: float
    assist: bool
    _nv: int
    _last_d: NDArray[np.float64]
    _tick_owners: tuple[Any, ...]
    _tick_args: tuple[Any, ...] | None
    _scratch: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]

    if TYPE_CHECKING:  # the controller's stage-by-stage methods, where a compiled call hands back to Python

        def _check(
            self, t: float, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike, distances: ArrayLike | None, samples: Any
        ) -> TickCheck: ...
        def _after_check(
            self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float
        ) -> TickResult: ...
        def _proceed(
            self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float
        ) -> TickResult: ...
        def _track_failed(
            self,
            chk: TickCheck,
            exc: ForceCtlError,
            J: NDArray[np.float64] | None,
            twin_state: TwinState | None,
            p: NDArray[np.float64] | None,
            timings: dict[str, float],
        ) -> TickResult: ...
        def _command(
            self,
            chk: TickCheck,
            p: NDArray[np.float64],
            J: NDArray[np.float64],
            twin_state: TwinState | None,
            cls: ClassifierResult,
            d: NDArray[np.float64],
            sigma: float,
            timings: dict[str, float],
            pc: Any,
            t0: float,
            resolve: bool = False,
            dq_des: NDArray[np.float64] | None = None,
        ) -> TickResult: ...
        def _result(
            self,
            command: tuple[float, float, NDArray[np.float64], bool, str],
            sigma: float,
            regime: Regime,
            cls: ClassifierResult,
            d: NDArray[np.float64],
            twin_state: TwinState | None,
            p: NDArray[np.float64],
            timings: dict[str, float],
        ) -> TickResult: ...

    def _whole_tick(
        self, t: float, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike, samples: Any, drill_on: bool, pc: Any, t0: float
    ) -> TickResult:
        """A tick with the twin: the safety check and stages 5-9 in one call (:func:`~forcectl.tick_kernel.checked_tick`).

        The supervisor's check is split around the call
        (:meth:`~forcectl.safety.SafetySupervisor.tick_kernel_args`, then
        :meth:`~forcectl.safety.SafetySupervisor.checked`); where the check
        does not let the kernel go on (``TickStatus.CHECK``: a stop, a finding
        to report) the tick goes on from the check as :meth:`step` does without
        the fused check, so its values are the same either way.
        """
        twin, sup = self.twin, self.safety
        state = self._tick_state()
        args = None
        if twin is not None and state is not None:
            args = sup.tick_kernel_args(t, q, F_H, force_part(F_T), samples=samples)
        if twin is None or state is None or args is None:  # not fused, or an input is not an array of its shape
            return self._check_apart(t, q, F_H, F_T, samples, drill_on, pc, t0)
        check, finish, go_on = args
        mode, refresh_due = 1, False
        try:
            mode, refresh_due = twin.begin_tick(t, drill_on=drill_on)
        except ForceCtlError:  # only the check runs; the twin's update refuses t again and the tick reports it
            go_on = False
        R, J, dq_des = self._scratch  # not handed out: reused
        p, out, dq = np.empty(3), np.empty(len(twin.names) + 6), np.empty(self._nv)
        t1 = pc()
        status, found, sigma, regime, code, check_code, F = checked_tick(
            check, (self.dt, self.assist, mode, refresh_due, go_on), state, finish, (p, R, J, out, dq_des, dq)
        )
        timings: dict[str, float] = {"safety": t1 - t0}
        if status == TickStatus.DONE:  # the common tick: only its TickResult is built
            result = (found, sigma, regime, code)
            return self._done(float(t), check_code, F, result, (p, out, dq), refresh_due, timings, t0, t1)
        chk = sup.checked(check_code, F)
        if status == TickStatus.CHECK:  # nothing after the check ran
            timings["safety"] = pc() - t0
            return self._after_check(chk, drill_on, timings, pc, t0)
        if status == TickStatus.KINEMATICS:  # nothing after the check ran (q is finite here: not reached)
            return self._proceed(chk, drill_on, timings, pc, t0)
        result, outputs = (found, sigma, regime, code), (p, J, out, dq_des, dq)
        return self._go_on(chk, status, result, outputs, refresh_due, timings, t0, t1)

    def _done(
        self,
        t: float,
        check_code: int,
        F: float,
        result: tuple[Any, float, int, int],
        outputs: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
        refresh_due: bool,
        timings: dict[str, float],
        t0: float,
        t1: float,
    ) -> TickResult:
        """The :class:`TickResult` of a tick :func:`~forcectl.tick_kernel.checked_tick` finished (``TickStatus.DONE``).

        The supervisor moves on past the check and the finish the kernel ran
        (:meth:`~forcectl.safety.SafetySupervisor.finished_tick`) without
        building the tick's :class:`~forcectl.safety.supervisor.TickCheck` and
        :class:`~forcectl.safety.TickOutcome`, which nobody reads on this
        tick; the result is the one :meth:`_go_on` gives. ``t``: the tick time
        as checked [s] (the check accepted it); ``result``: the kernel's
        ``(twin, sigma, regime, code)``; ``outputs``: ``(p, out, dq)`` as it
        wrote them.
        """
        twin, sup, fixtures = self.twin, self.safety, self.fixtures
        assert twin is not None  # the fused calls run with a twin only
        found, sigma, regime, code = result
        p, out, dq = outputs
        pc = time.perf_counter
        p.setflags(write=False)
        try:
            twin_state = twin.tick_state(out, found, F, t, refresh_due)
        except ForceCtlError as exc:  # the refresh refused: as the twin's update would have
            return self._track_failed(sup.checked(check_code, F), exc, None, None, None, timings)
        _, report = sup.finished_tick(check_code, dq, code)
        cls = twin_state.classification
        d = self._last_d = twin_state.distances
        timings["tick"] = pc() - t1
        if fixtures is not None:
            fixtures.none_active()
        res = self._result((t, F, dq, True, report), sigma, REGIMES[regime], cls, d, twin_state, p, timings)
        timings["total"] = pc() - t0
        return res

    def _check_apart(
        self, t: float, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike, samples: Any, drill_on: bool, pc: Any, t0: float
    ) -> TickResult:
        """A tick with the twin whose check is its own call (:meth:`SafetySupervisor.check`), then :meth:`_after_check`."""
        chk = self._check(t, q, F_H, F_T, None, samples)
        return self._after_check(chk, drill_on, {"safety": pc() - t0}, pc, t0)

    def _fused(self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float) -> TickResult:
        """Stages 5-9 in one compiled call (:func:`forcectl.tick_kernel.fused_tick`), after a check in Python.

        The tick of a check that reported something or was not fused (see
        :meth:`_whole_tick`); it goes on as :meth:`_go_on` says.
        """
        twin, sup = self.twin, self.safety
        state = self._tick_state()
        finish = sup.finish_kernel_args()
        t, F = chk.t, chk.force_norm
        if twin is None or state is None or finish is None or not 0.0 <= F < math.inf:
            return self._proceed(chk, drill_on, timings, pc, t0)
        try:
            mode, refresh_due = twin.begin_tick(t, drill_on=drill_on)
        except ForceCtlError:  # the twin's update refuses it again and the tick reports it
            return self._proceed(chk, drill_on, timings, pc, t0)
        R, J, dq_des = self._scratch  # not handed out: reused
        p, out, dq = np.empty(3), np.empty(len(twin.names) + 6), np.empty(self._nv)
        t1 = pc()
        status, found, sigma, regime, code = fused_tick(
            (t, chk.q, chk.F_H, chk.F_T, F, self.dt, chk.dq_lower, chk.dq_upper, self.assist, mode, refresh_due),
            state,
            finish,
            (p, R, J, out, dq_des, dq),
        )
        if status == TickStatus.KINEMATICS:  # nothing ran (q is finite here: not reached)
            return self._proceed(chk, drill_on, timings, pc, t0)
        result, outputs = (found, sigma, regime, code), (p, J, out, dq_des, dq)
        return self._go_on(chk, status, result, outputs, refresh_due, timings, t0, t1)

    def _go_on(
        self,
        chk: TickCheck,
        status: int,
        result: tuple[Any, float, int, int],
        outputs: tuple[NDArray[np.float64], ...],
        refresh_due: bool,
        timings: dict[str, float],
        t0: float,
        t1: float,
    ) -> TickResult:
        """After the compiled call: the twin's and the supervisor's results, or the stages' Python methods from ``status``.

        ``result``: the kernel's ``(twin, sigma, regime, code)``; ``outputs``:
        ``(p, J, out, dq_des, dq)`` as it wrote them; ``t0``, ``t1``: the
        tick's start and the call's [s, ``time.perf_counter``].
        """
        twin, sup, fixtures = self.twin, self.safety, self.fixtures
        assert twin is not None  # the fused calls run with a twin only
        found, sigma, regime, code = result
        p, J, out, dq_des, dq = outputs
        pc, t, F = time.perf_counter, chk.t, chk.force_norm
        p.setflags(write=False)
        try:
            twin_state = twin.tick_state(out, found, F, t, refresh_due)
        except ForceCtlError as exc:  # the refresh refused: as the twin's update would have
            return self._track_failed(chk, exc, None, None, None, timings)
        cls = twin_state.classification
        d = self._last_d = twin_state.distances
        timings["tick"] = pc() - t1
        if status == TickStatus.DONE:
            if fixtures is not None:
                fixtures.none_active()
            finished = sup.finished(dq, code)
            command = (t, F, finished.dq, finished.drill_enabled, finished.report)
            res = self._result(command, sigma, REGIMES[regime], cls, d, twin_state, p, timings)
            timings["total"] = pc() - t0
            return res
        if status == TickStatus.TWIN_REFRESH or status == TickStatus.GAIN:
            try:
                sigma_sched = self.schedule.update(F, cls.U, t)
            except ForceCtlError as exc:
                return self._track_failed(chk, exc, J, twin_state, p, timings)
            sigma = sigma_sched if self.assist else 1.0
        elif fixtures is not None and status != TickStatus.FIXTURES:
            fixtures.none_active()  # the kernel found that no fixture acts
        if status == TickStatus.FINISH:
            return self._command(chk, p, J, twin_state, cls, d, sigma, timings, pc, t0, dq_des=dq_des)
        return self._command(chk, p, J, twin_state, cls, d, sigma, timings, pc, t0, resolve=status == TickStatus.SOLVE)

    def _tick_state(self) -> tuple[Any, ...] | None:
        """The fused tick's state argument from its owners' accessors, or None when the tick cannot be fused.

        Gathered again whenever an owner (model, twin, schedule, solver,
        fixtures) is another object: the arrays are the owners' own (shared).
        """
        owners = (self.model, self.twin, self.schedule, self.solver, self.fixtures)
        if owners != self._tick_owners:
            self._tick_owners = owners
            tables = self.model.kernel_tables()
            twin, fixtures = self.twin, self.fixtures
            self._tick_args = None
            if twin is not None and tables is not None and self.solver.solves_in_kernel:
                self._tick_args = (
                    tables,
                    twin.tick_kernel_state,
                    twin.classifier.kernel_state.rules,
                    self.schedule.kernel_state,
                    _NO_FIXTURES if fixtures is None else fixtures.kernel_state,
                    self.solver.kernel_state,
                )
        return self._tick_args
