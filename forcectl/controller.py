"""The situational-aware controller: one control tick, composing every part.

Per tick (the only place that knows this order)::

    inputs checked (finite, shapes)              -> else zero velocity, latched fault
    twin.update(tip, |F_T|, t) or distances      -> operating structure, U
    GainSchedule.update(|F_T|, U, t)             -> sigma (held at 1.0 when assist=False)
    AdmittanceSolver.solve(q, F_H, sigma, dt)    -> dq within the joint bounds
    solver failure                               -> zero velocity for this tick

Faults are latched: once a tick has faulted, every following tick commands
zero velocity and carries the same :class:`~forcectl.errors.SafetyFault`
until :meth:`SituationalAwareController.reset` is called.

Safety-layer hook points are marked ``# safety:``; the safety layer
(``forcectl.safety``) plugs in there.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import as_finite_vector, check_positive
from .classifier import ClassifierResult, StructureClassifier
from .config import AdmittanceParams, GainParams, StructureTable
from .errors import ForceCtlError, InputError, SafetyFault, SolverError
from .gains import GainSchedule, Regime

if TYPE_CHECKING:  # imported lazily: the admittance and twin packages pull in Pinocchio / edt
    from .admittance import AdmittanceSolver, RobotModel
    from .twin import DigitalTwin, TwinState

__all__ = ["SituationalAwareController", "TickResult"]

_HISTORY = 50


@dataclass(frozen=True)
class TickResult:
    """Outcome of one control tick.

    Attributes:
        t: Controller time [s].
        dq: Commanded joint velocity (nv,) [rad/s or m/s]; zeros on a fault or stop.
        sigma: Gain used this tick (1.0 when assistance is off).
        regime: Gain-schedule regime ("free", "contact", "decay").
        operating: Name of the operating structure, or None.
        U: Force threshold in force [N].
        safety_limit: U + safety margin [N].
        fallback: Contact without an operating structure (conservative U used).
        force_norm: |F_T| [N].
        distances: Signed distances used (table order) [m], read-only.
        twin: The twin state, when a twin supplied the distances.
        fault: The latched fault, or None.
        stopped: True when the command was forced to zero (fault, stale data, solver failure).
        solver_error: The solver failure of this tick, if any.
        timings: Seconds spent per part ("twin", "gains", "solver", "total").
    """

    t: float
    dq: NDArray[np.float64]
    sigma: float
    regime: Regime
    operating: str | None
    U: float
    safety_limit: float
    fallback: bool
    force_norm: float
    distances: NDArray[np.float64]
    twin: TwinState | None = None
    fault: SafetyFault | None = None
    stopped: bool = False
    solver_error: SolverError | None = None
    timings: dict[str, float] = field(default_factory=dict)


class SituationalAwareController:
    """Admittance control whose gain follows the force on the operating structure.

    Args:
        model: The robot model (tool tip, Jacobian, joint limits).
        table: Structure table; defaults to the twin's table, else the paper's.
        gains: Gain-schedule parameters (paper defaults).
        admittance: Admittance gains G, weights W, damping.
        backend: QP backend name for the solver (None: the solver's default).
        twin: A DigitalTwin supplying distances from the tool-tip position; when
            None, :meth:`step` needs ``distances``.
        dt: Control period [s] (1/500 by default).
        assist: False holds sigma at 1.0 (plain admittance control, the
            unassisted condition); the schedule still runs so the regime is reported.
    """

    def __init__(
        self,
        model: RobotModel,
        *,
        table: StructureTable | None = None,
        gains: GainParams | None = None,
        admittance: AdmittanceParams | None = None,
        backend: str | None = None,
        safety: Any = None,
        twin: DigitalTwin | None = None,
        dt: float = 1.0 / 500.0,
        assist: bool = True,
    ):
        from .admittance import AdmittanceSolver

        self.model = model
        self.twin = twin
        if table is None:
            table = twin.anatomy.structures if twin is not None else StructureTable.default()
        self.table = table
        self.gain_params = gains if gains is not None else GainParams()
        self.schedule = GainSchedule(self.gain_params)
        self.classifier = StructureClassifier(table, self.gain_params.contact_threshold)
        self.admittance_params = admittance if admittance is not None else AdmittanceParams()
        kwargs: dict[str, Any] = {} if backend is None else {"backend": backend}
        self.solver: AdmittanceSolver = AdmittanceSolver(model, self.admittance_params, **kwargs)
        self.dt = check_positive("dt", dt)
        self.assist = bool(assist)
        self.safety = safety  # safety: the supervisor from forcectl.safety plugs in here
        self._nv = int(model.nv)
        self._zero = np.zeros(self._nv)
        self._zero.setflags(write=False)
        self._fault: SafetyFault | None = None
        self._history: deque[TickResult] = deque(maxlen=_HISTORY)
        self._dq_prev = np.zeros(self._nv)

    # -- state ------------------------------------------------------------
    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self._fault

    @property
    def history(self) -> tuple[TickResult, ...]:
        """The last ticks (oldest first), at most 50."""
        return tuple(self._history)

    def engage(self, t: float, q: ArrayLike) -> None:
        """Start (or restart) from the measured state with zero velocity."""
        as_finite_vector("q", q, self._nv)
        self.schedule.reset()
        self._dq_prev = np.zeros(self._nv)
        # safety: supervisor engage (tare check, watchdog reset)

    def reset(self) -> None:
        """Leave the latched fault state; the next tick starts from zero velocity."""
        self._fault = None
        self.schedule.reset()
        self._dq_prev = np.zeros(self._nv)

    # -- the tick -----------------------------------------------------------
    def _latch(
        self, signal: str, reason: str, t: float, element: int | None = None, value: Any = None, limit: Any = None
    ) -> SafetyFault:
        if self._fault is None:
            self._fault = SafetyFault(
                signal, reason, element=element, value=value, limit=limit, t=t, history=tuple(self._history)
            )
        return self._fault

    def _stopped(
        self,
        t: float,
        force_norm: float,
        reason_fault: SafetyFault | None,
        solver_error: SolverError | None = None,
        timings: dict[str, float] | None = None,
        cls: ClassifierResult | None = None,
        distances: NDArray[np.float64] | None = None,
        twin_state: TwinState | None = None,
    ) -> TickResult:
        U = cls.U if cls is not None else float(self.table.thresholds.min())
        d = distances if distances is not None else np.full(len(self.table), np.nan)
        res = TickResult(
            t=t,
            dq=self._zero,
            sigma=self.schedule.sigma,
            regime=self.schedule.regime,
            operating=cls.name if cls is not None else None,
            U=U,
            safety_limit=U + self.table.safety_margin,
            fallback=cls.fallback if cls is not None else False,
            force_norm=force_norm,
            distances=d,
            twin=twin_state,
            fault=reason_fault,
            stopped=True,
            solver_error=solver_error,
            timings=timings or {},
        )
        self._dq_prev = np.zeros(self._nv)
        self._history.append(res)
        return res

    def step(
        self,
        t: float,
        q: ArrayLike,
        F_H: ArrayLike,
        F_T: ArrayLike,
        distances: ArrayLike | None = None,
        *,
        samples: Any = None,
    ) -> TickResult:
        """Run one control tick.

        Args:
            t: Controller time [s].
            q: Measured joint positions (nq,).
            F_H: Hand wrench at the tool tip, world axes (6,) [N, N*m].
            F_T: Tool-tissue force on the tool, world axes (3,) [N] (a 6-vector's
                force part is used).
            distances: Signed distances d_n [m] in table order; required when the
                controller has no twin, ignored otherwise.
            samples: Sensor freshness information for the safety layer.

        Returns:
            The tick result; ``dq`` is zero whenever ``fault`` is set or ``stopped``.
        """
        t0 = time.perf_counter()
        if self._fault is not None:
            return self._stopped(float(t), float("nan"), self._fault)
        # safety: pre-tick checks (freshness, status words, ranges) go here
        try:
            tt = float(t)
            if not np.isfinite(tt):
                raise InputError("t", "must be finite", value=t)
            qv = as_finite_vector("q", q, self._nv)
            fh = as_finite_vector("F_H", F_H, 6)
            ft_raw = np.asarray(F_T, dtype=np.float64)
            ft = as_finite_vector("F_T", ft_raw[:3] if ft_raw.shape == (6,) else ft_raw, 3)
        except InputError as exc:
            fault = self._latch(
                exc.signal, exc.reason, float(t) if np.isfinite(float(t)) else float("nan"), exc.element, exc.value
            )
            return self._stopped(float(t), float("nan"), fault)
        force_norm = float(np.sqrt(ft @ ft))

        timings: dict[str, float] = {}
        twin_state = None
        J = None
        try:
            if self.twin is not None:
                p, _R, J = self.model.tip_and_jacobian(qv)
                twin_state = self.twin.update(p, force_norm, tt)
                cls = twin_state.classification
                d = twin_state.distances
            else:
                if distances is None:
                    raise InputError("distances", "required when the controller has no digital twin")
                d = as_finite_vector("distances", distances, len(self.table))
                cls = self.classifier.classify(d, force_norm)
            t1 = time.perf_counter()
            timings["twin"] = t1 - t0
            sigma_sched = self.schedule.update(force_norm, cls.U, tt)
            sigma = sigma_sched if self.assist else 1.0
            t2 = time.perf_counter()
            timings["gains"] = t2 - t1
        except ForceCtlError as exc:
            signal = getattr(exc, "signal", getattr(exc, "parameter", "controller"))
            fault = self._latch(str(signal), str(exc), tt, getattr(exc, "element", None), getattr(exc, "value", None))
            return self._stopped(tt, force_norm, fault, timings=timings, twin_state=twin_state)

        try:
            dq = self.solver.solve(qv, fh, sigma, self.dt, J=J)
        except SolverError as exc:
            timings["solver"] = time.perf_counter() - t2
            return self._stopped(
                tt, force_norm, None, solver_error=exc, timings=timings, cls=cls, distances=d, twin_state=twin_state
            )
        # safety: post-solve limits (acceleration, Cartesian cap, braking) go here
        t3 = time.perf_counter()
        timings["solver"] = t3 - t2
        timings["total"] = t3 - t0
        dq.setflags(write=False)
        d = np.array(d)
        d.setflags(write=False)
        res = TickResult(
            t=tt,
            dq=dq,
            sigma=sigma,
            regime=self.schedule.regime,
            operating=cls.name,
            U=cls.U,
            safety_limit=cls.safety_limit,
            fallback=cls.fallback,
            force_norm=force_norm,
            distances=d,
            twin=twin_state,
            fault=None,
            stopped=False,
            timings=timings,
        )
        self._dq_prev = dq
        self._history.append(res)
        return res
