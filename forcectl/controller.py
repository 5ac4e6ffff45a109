"""The situational-aware controller: one control tick, composing every part.

Per tick (this order; with a twin, the stages after the check run as one
compiled call, :mod:`forcectl.tick_kernel`, in the same order)::

    safety.check: t, q, F_H, F_T, distances, samples  -> else stop (zero velocity); latched fault
                  (finite, shapes, ranges, freshness,     on bad input, hold on stale data
                  status words, hard force limit)
    twin.update(tip, |F_T|, t) or distances      -> operating structure, U
    GainSchedule.update(|F_T|, U, t)             -> sigma (held at 1.0 when assist=False)
    fixtures.rows(twin state, J, F_T)            -> virtual-fixture rows A dq >= b (twin only)
    AdmittanceSolver.solve(q, F_H, sigma, dt,    -> dq within the joint bounds and the safety
        dq_lower, dq_upper = safety window,          layer's acceleration / braking window and
        A_ineq, b_ineq = fixture rows)               the fixtures' approach-velocity bounds
    solver failure                               -> zero velocity for this tick (latched after 5)
    safety.finish: velocity caps, tool-tip speed cap, acceleration, braking -> the command

Faults are latched by the safety layer (:class:`forcectl.safety.SafetySupervisor`,
``self.safety``, ``# safety:`` marks its calls): once a tick has faulted, every
following tick commands zero velocity, disables the drill
(``TickResult.drill_enabled``) and carries the same :class:`~forcectl.errors.SafetyFault`
until :meth:`SituationalAwareController.reset` succeeds, only once the cause is gone.
"""

from __future__ import annotations

import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import check_positive
from .admittance.warmup import warm_fixture_rows, warm_resolve
from .classifier import ClassifierResult, ClassifierRule, StructureClassifier
from .compiled_tick import CompiledTick, Handover, force_part
from .config import AdmittanceParams, GainParams, StructureTable
from .errors import ConfigError, ForceCtlError, SafetyFault, SolverError
from .gains import GainSchedule
from .safety import SafetyParams, SafetySupervisor, TickOutcome
from .safety.recovery import RecoveryMode
from .safety.supervisor import TickCheck
from .tick_kernel import TickStatus
from .tick_result import TickResult, TickValues

if TYPE_CHECKING:  # imported lazily: the admittance and twin packages pull in Pinocchio / edt
    from .admittance import AdmittanceSolver, RobotModel
    from .twin import DigitalTwin, TwinState

__all__ = ["SituationalAwareController", "TickResult"]

_HISTORY = 50
_WRENCH = (6,)


class SituationalAwareController:
    """Admittance control whose gain follows the force on the operating structure.

    Args:
        model: The robot model (tool tip, Jacobian, joint limits).
        table: Structure table; defaults to the twin's table, else the paper's.
        gains: Gain-schedule parameters (paper defaults).
        admittance: Admittance gains G, weights W, damping.
        backend: QP backend name for the solver (None: the solver's default).
        safety: The safety layer: :class:`~forcectl.safety.SafetyParams` (a
            supervisor is built from them and the model's limits), a ready
            :class:`~forcectl.safety.SafetySupervisor` (e.g. with registered,
            tared sensors), or None for the default parameters.
        twin: A DigitalTwin supplying distances from the tool-tip position; when
            None, :meth:`step` needs ``distances``.
        dt: Control period [s] (1/500 by default).
        assist: False holds sigma at 1.0 (plain admittance control, the
            unassisted condition); the schedule still runs so the regime is reported.
        classifier_rule: Operating-structure rule used with ``distances``
            ("critical_first" or "closest", see :mod:`forcectl.classifier`); with a
            twin, the twin's classifier decides.
        fixtures: Virtual fixtures (:mod:`forcectl.admittance.fixtures`): None
            (default) runs them whenever there is a twin and the table gives a
            structure a fixture (every critical structure by default); False turns
            them off; True requires them. Active ones are in ``self.fixtures.active``.
    """

    #: Run the safety check and stages 5-9 as one compiled call where the parts allow it (a
    #: twin, a compiled robot model, the ``"boxqp"`` solver; :mod:`forcectl.compiled_tick`).
    #: False runs every stage through its Python method: the reference the tests compare with.
    compiled: bool = True

    def __init__(
        self,
        model: RobotModel,
        *,
        table: StructureTable | None = None,
        gains: GainParams | None = None,
        admittance: AdmittanceParams | None = None,
        backend: str | None = None,
        safety: SafetyParams | SafetySupervisor | None = None,
        twin: DigitalTwin | None = None,
        dt: float = 1.0 / 500.0,
        assist: bool = True,
        classifier_rule: ClassifierRule = "critical_first",
        recovery: RecoveryMode | None = None,
        fixtures: bool | None = None,
    ):
        from .admittance import AdmittanceSolver
        from .admittance.fixtures import fixtures_for

        self.model = model
        self.twin = twin
        if table is None:
            table = twin.anatomy.structures if twin is not None else StructureTable.default()
        self.table = table
        self.gain_params = gains if gains is not None else GainParams()
        self.schedule = GainSchedule(self.gain_params)
        lam_min = float(table.thresholds.min())
        if not self.gain_params.contact_threshold < lam_min:  # C >= U refused at load time, not mid-run
            raise ConfigError(
                "gains.contact_threshold",
                self.gain_params.contact_threshold,
                f"must be < every structure's force threshold (smallest: {lam_min} N)",
            )
        self.classifier = StructureClassifier(table, self.gain_params.contact_threshold, classifier_rule)
        self.fixtures = fixtures_for(table, twin, fixtures)
        self.admittance_params = admittance if admittance is not None else AdmittanceParams()
        kwargs: dict[str, Any] = {} if backend is None else {"backend": backend}
        self.solver: AdmittanceSolver = AdmittanceSolver(model, self.admittance_params, **kwargs)
        self.dt = check_positive("dt", dt)
        self.assist = bool(assist)
        self._nv = int(model.nv)
        # safety: the supervisor owns validation, limits and the latched fault
        if isinstance(safety, SafetySupervisor):
            if safety.limits.nv != self._nv or abs(safety.limits.dt - self.dt) > 1e-12:
                raise ConfigError(
                    "safety", safety, f"supervisor built for nv={safety.limits.nv}, dt={safety.limits.dt}"
                )
            self.safety = safety
        elif safety is None or isinstance(safety, SafetyParams):
            self.safety = SafetySupervisor.for_model(model, safety, self.dt, n_structures=len(table))
        else:
            raise ConfigError("safety", safety, "expected SafetyParams, SafetySupervisor or None")
        self._history: deque[TickResult] = deque(maxlen=_HISTORY)
        self._U_min = float(table.thresholds.min())  # U reported on a stop before any classification
        no_distances = np.full(len(table), np.nan)
        no_distances.setflags(write=False)
        # the distances reported when q is invalid: the last known ones, as found (an array) or the last tick's
        self._last_d: NDArray[np.float64] | TickResult = no_distances
        #: The fault-recovery law (None: a latched fault always stops); see :mod:`forcectl.safety.recovery`.
        self.recovery: RecoveryMode | None = recovery
        # the compiled tick of the parts it was built from (built again when one is another object)
        self._compiled_owners: tuple[Any, ...] = ()
        self._compiled: CompiledTick | None = None

    # -- state ------------------------------------------------------------
    @property
    def fault(self) -> SafetyFault | None:
        """The latched fault, or None."""
        return self.safety.fault

    @property
    def velocity_limits(self) -> NDArray[np.float64]:
        """Joint velocity caps in force [rad/s or m/s] (read-only)."""
        return self.safety.velocity_limits

    @property
    def acceleration_limits(self) -> NDArray[np.float64]:
        """Joint acceleration limits a_max in force [rad/s^2 or m/s^2] (read-only)."""
        return self.safety.acceleration_limits

    @property
    def cartesian_speed_limit(self) -> float:
        """Tool-tip linear speed cap [m/s]."""
        return self.safety.cartesian_speed_limit

    @property
    def force_limit(self) -> float:
        """Hard limit on |F_T| [N] (sustained above it for more than 10 ms latches a fault)."""
        return self.safety.force_limit

    @property
    def history(self) -> tuple[TickResult, ...]:
        """The last ticks (oldest first), at most 50."""
        return tuple(self._history)

    def engage(self, t: float, q: ArrayLike) -> None:
        """Start (or restart) from the measured state with zero velocity.

        Raises:
            SafetyFault: (not latched) refused: a fault is latched, a registered
                sensor has no valid tare or is saturated, q is non-finite or
                outside the joint limits.
        """
        self.safety.engage(t, q)  # safety: tare check, watchdogs started, dq(k-1) = 0
        self.schedule.reset()
        qa = np.array(q, dtype=np.float64)
        warm = self._compiled_tick() is not None  # its handovers' kernels, loaded now rather than on a tick
        if warm:
            warm_resolve(self.solver, qa, self.dt)
        if self.twin is not None:  # distances known from the first tick on, whatever it does
            tip, _ = self.model.tool_pose(qa)
            tip_patient = self.twin.base_to_patient(tip)
            if warm and self.fixtures is not None:
                warm_fixture_rows(self.fixtures, tip_patient, self.model.jacobian(qa))
            try:
                self._last_d = self.twin.query(tip_patient).distances
            except ForceCtlError:  # the tool is outside the anatomy's volume: the first tick's update tells
                pass

    def reset(self) -> None:
        """Leave the latched fault state once its cause is gone; the next tick starts from zero velocity.

        Raises:
            SafetyFault: refused, naming the cause still present on the last tick.
        """
        self.safety.reset()  # safety: refuses while the cause is present
        self.schedule.reset()

    # -- the tick -----------------------------------------------------------
    def _stopped(
        self,
        t: float,
        force_norm: float,
        out: TickOutcome,
        solver_error: SolverError | None = None,
        timings: dict[str, float] | None = None,
        cls: ClassifierResult | None = None,
        distances: NDArray[np.float64] | None = None,
        twin_state: TwinState | None = None,
        tip: NDArray[np.float64] | None = None,
        recovery: bool = False,
    ) -> TickResult:
        U = cls.U if cls is not None else self._U_min
        d = distances if distances is not None else self._known_distances()
        operating, fallback = (cls.name, cls.fallback) if cls is not None else (None, False)
        values = TickValues(out.dq, operating, U, U + self.table.safety_margin, fallback, d, twin_state, tip)
        res = TickResult(
            t=t,
            sigma=self.schedule.sigma,
            regime=self.schedule.regime,
            force_norm=force_norm,
            outputs=values,
            fault=out.fault,
            stopped=not recovery,
            solver_error=solver_error,
            timings=timings or {},
            drill_enabled=out.drill_enabled,
            hold=out.hold,
            report=out.report,
            recovery=recovery,
        )
        return res

    def _known_distances(self) -> NDArray[np.float64]:
        """The last known distances [m]: the last ones found, else the last tick's (NaN before any)."""
        last = self._last_d
        return last.distances if isinstance(last, TickResult) else last

    def _situation(
        self, q: NDArray[np.float64], force_norm: float, t: float, distances: NDArray[np.float64] | None, drill_on: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], TwinState | None, ClassifierResult, NDArray[np.float64]]:
        """Tip, Jacobian, twin state, classification and distances at the validated ``q`` (raises ForceCtlError).

        The twin is updated on every tick that has a valid q, stopped ticks
        included (bone removed while the robot stands is tracked; the distances
        stay defined); a non-finite |F_T| is passed as 0 N (nothing classified).
        """
        p, _R, J = self.model.tip_and_jacobian(q)
        p.setflags(write=False)
        F = force_norm if force_norm == force_norm else 0.0
        if self.twin is not None:
            twin_state = self.twin.update(p, F, t, drill_on=drill_on)
            cls = twin_state.classification
            d = twin_state.distances  # read-only, as every TwinState array
        else:
            if distances is None:
                raise ConfigError("distances", None, "required when the controller has no digital twin")
            twin_state = None
            d = distances
            cls = self.classifier.classify(d, F)
            if d.flags.writeable:  # the supervisor's private copy: freeze it rather than copy it again
                d.setflags(write=False)
        self._last_d = d
        return p, J, twin_state, cls, d

    def _stop_tick(self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float) -> TickResult:
        """A tick that does not run the admittance: situation tracked, the stop (or the recovery) commanded."""
        sup = self.safety
        tt, force_norm, qv = chk.t, chk.force_norm, chk.q
        if qv is None:
            return self._stopped(tt, force_norm, sup.finish(None), timings=timings)
        t1 = pc()
        try:
            dist = chk.distances if self.twin is None else None
            p, J, twin_state, cls, d = self._situation(qv, force_norm, tt, dist, drill_on and chk.fault is None)
        except ForceCtlError:  # nothing to classify from: the stop goes on without a situation
            J_stop = self.model.jacobian(qv) if sup.moving else None
            return self._stopped(tt, force_norm, sup.finish(None, J_stop), timings=timings)
        timings["twin"] = pc() - t1
        rec = self.recovery
        if rec is not None and chk.fault is not None and rec.applies(chk.fault) and sup.recovery_allowed():
            fh, ft = chk.F_H, chk.F_T
            if fh is not None and ft is not None:
                cmd = rec.command(J, fh, ft, self._critical_normal(twin_state, cls))
                # a refused withdrawal is the stop (immediate with the default stop policy), not a ramp down
                out = sup.finish_recovery(cmd.dq, J) if not cmd.refused else sup.finish(None, J if sup.moving else None)
                timings["total"] = pc() - t0
                return self._stopped(
                    tt,
                    force_norm,
                    out,
                    timings=timings,
                    cls=cls,
                    distances=d,
                    twin_state=twin_state,
                    tip=p,
                    recovery=not out.stopped,
                )
        # a ramped stop (finite stop deceleration) keeps the tool-tip cap: it needs J at the measured q
        out = sup.finish(None, J if sup.moving else None)
        return self._stopped(tt, force_norm, out, timings=timings, cls=cls, distances=d, twin_state=twin_state, tip=p)

    def _critical_normal(self, twin_state: TwinState | None, cls: ClassifierResult) -> NDArray[np.float64] | None:
        """Outward normal (base axes) of the closest structure when it is critical and within its margin."""
        if twin_state is None:
            return None
        i = self.table.names.index(twin_state.closest)
        s = self.table[i]
        if not s.is_critical or not twin_state.closest_distance <= s.margin:
            return None
        R_pb = self.twin.registration[:3, :3] if self.twin is not None else np.eye(3)
        n = R_pb.T @ np.asarray(twin_state.normal)
        norm = float(np.linalg.norm(n))
        return n / norm if norm > 0 else None

    def step(
        self,
        t: float,
        q: ArrayLike,
        F_H: ArrayLike,
        F_T: ArrayLike,
        distances: ArrayLike | None = None,
        *,
        samples: Any = None,
        drill_on: bool = True,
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
            samples: Sensor freshness information for the safety layer: a
                ``hal.ForceEstimate``, a mapping ``{sensor: WrenchSample}``, or
                None (freshness and status words are then not checked).
            drill_on: The drill spins this tick (the twin removes bone only then;
                on a latched fault the drill counts as off).

        Returns:
            The tick result; ``dq`` is zero whenever ``fault`` is set or ``stopped``
            (with the default immediate stop), except on a recovery tick
            (``recovery``: withdrawal only, see :mod:`forcectl.safety.recovery`).
        """
        pc = time.perf_counter
        t0 = pc()
        compiled = self._compiled_tick()
        if compiled is not None:  # 4-9: the check and stages 5-9 in one compiled call
            done = compiled.whole_tick(t, q, F_H, F_T, samples, drill_on, self.dt, self.assist, t0)
            res = self._go_on(done, drill_on, pc, t0) if isinstance(done, Handover) else done
        else:
            chk = self._check(t, q, F_H, F_T, distances, samples)  # 4. safety: every input validated
            res = self._after_check(chk, drill_on, {"safety": pc() - t0}, pc, t0)
        self._last_d = res  # its distances, read when needed (_known_distances)
        self._history.append(res)
        return res

    def _compiled_tick(self) -> CompiledTick | None:
        """The compiled tick of the controller's parts (:attr:`compiled`), or None: the stages one by one.

        Built again whenever a part (model, twin, schedule, solver, fixtures,
        supervisor) is another object than the one it was built from.
        """
        owners = (self.model, self.twin, self.schedule, self.solver, self.fixtures, self.safety)
        if owners != self._compiled_owners:
            self._compiled_owners = owners
            self._compiled = CompiledTick.of(*owners)
        return self._compiled if self.compiled else None

    def _after_check(self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float) -> TickResult:
        """The tick after its safety check: the stop, the compiled call of stages 5-9, or the stages one by one."""
        if not chk.proceed or chk.q is None or chk.F_H is None:  # proceed implies valid q and F_H
            return self._stop_tick(chk, drill_on, timings, pc, t0)
        compiled = self._compiled_tick()
        if compiled is not None:  # stages 5-9 in one compiled call
            done = compiled.after_check(chk, drill_on, self.dt, self.assist, timings, t0)
            if done is not None:
                return self._go_on(done, drill_on, pc, t0) if isinstance(done, Handover) else done
        return self._proceed(chk, drill_on, timings, pc, t0)

    def _go_on(self, h: Handover, drill_on: bool, pc: Any, t0: float) -> TickResult:
        """The tick after a compiled call that stopped before its end: the stages' methods from ``h.status``.

        The stages before the stop wrote what their methods would have
        (:class:`~forcectl.tick_kernel.TickStatus` says which stage needs
        Python); no stage after it ran.
        """
        chk, status, timings = h.chk, h.status, h.timings
        if status == TickStatus.CHECK:  # nothing after the check ran
            return self._after_check(chk, drill_on, timings, pc, t0)
        if status == TickStatus.KINEMATICS:  # nothing after the check ran (q is finite here: not reached)
            return self._proceed(chk, drill_on, timings, pc, t0)
        twin_state, p, J = h.twin_state, h.tip, h.J
        if twin_state is None:  # 5. the twin's refresh refused the tick
            assert h.error is not None
            return self._track_failed(chk, h.error, None, None, None, timings)
        cls = twin_state.classification
        d = self._last_d = twin_state.distances
        sigma = h.sigma
        assert p is not None and J is not None  # the kinematics ran
        if status == TickStatus.TWIN_REFRESH or status == TickStatus.GAIN:  # 6. the gain in Python
            try:
                sigma_sched = self.schedule.update(chk.force_norm, cls.U, chk.t)
            except ForceCtlError as exc:
                return self._track_failed(chk, exc, J, twin_state, p, timings)
            sigma = sigma_sched if self.assist else 1.0
        if status == TickStatus.FINISH:  # 9. the compiled finish refused the solution
            return self._command(chk, p, J, twin_state, cls, d, sigma, timings, pc, t0, dq_des=h.dq_des)
        # 7-8: the fixtures' rows (FIXTURES; after the gain in Python), the solver's own path (SOLVE)
        return self._command(chk, p, J, twin_state, cls, d, sigma, timings, pc, t0, resolve=status == TickStatus.SOLVE)

    def _proceed(self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any, t0: float) -> TickResult:
        """Stages 2-5 of a proceeding tick, each through its concept's Python method."""
        situation = self._track(chk, drill_on, timings, pc)  # 2. twin (or distances) and 3. gains
        if isinstance(situation, TickResult):
            return situation
        p, J, twin_state, cls, d, sigma = situation
        return self._command(chk, p, J, twin_state, cls, d, sigma, timings, pc, t0)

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
    ) -> TickResult:
        """Stages 4 and 5: rows and QP (``resolve``: after a failed compiled solve; ``dq_des``: known), the finish."""
        t3 = pc()
        if dq_des is None:
            try:
                # 4. fixtures and the QP (resolve: the rest of solve() after the compiled solve, on the same rows)
                dq_des = self._admittance(chk, J, twin_state, sigma, resolve)
            except SolverError as exc:
                timings["solver"] = pc() - t3
                out = self.safety.solver_failed(exc, J, sigma=sigma)
                return self._stopped(
                    chk.t, chk.force_norm, out, exc, timings, cls=cls, distances=d, twin_state=twin_state, tip=p
                )
        t4 = pc()
        timings["solver"] = t4 - t3
        out = self.safety.finish(dq_des, J, sigma=sigma)  # 5. safety: the final limits, always enforced
        if out.stopped:
            return self._stopped(chk.t, chk.force_norm, out, None, timings, cls, d, twin_state, p)
        t5 = pc()
        timings["safety"] += t5 - t4
        timings["total"] = t5 - t0
        regime = self.schedule.regime
        return TickResult.commanded(
            chk.t, chk.force_norm, out.dq, out.drill_enabled, out.report, sigma, regime, cls, d, twin_state, p, timings
        )

    def _check(
        self, t: float, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike, distances: ArrayLike | None, samples: Any
    ) -> TickCheck:
        """Stage 1: the safety check (finite, shapes, ranges, freshness, status words, hard force limit).

        A 6-vector F_T gives its force part; the distances go to the check only without a twin.
        """
        return self.safety.check(t, q, F_H, force_part(F_T), distances if self.twin is None else None, samples=samples)

    def _track(
        self, chk: TickCheck, drill_on: bool, timings: dict[str, float], pc: Any
    ) -> TickResult | tuple[Any, Any, Any, Any, Any, float]:
        """Stages 2 and 3 of a proceeding tick: the situation (twin or distances), then the gain.

        Returns:
            (tip, J, twin state, classification, distances, sigma), or the stopping
            :class:`TickResult` when the twin or the classifier failed (a latched fault).
        """
        twin_state, J, p = None, None, None
        qv = chk.q
        assert qv is not None  # a proceeding tick has a valid q
        t1 = pc()
        try:
            p, J, twin_state, cls, d = self._situation(qv, chk.force_norm, chk.t, chk.distances, drill_on)
            t2 = pc()
            timings["twin"] = t2 - t1
            sigma_sched = self.schedule.update(chk.force_norm, cls.U, chk.t)
            sigma = sigma_sched if self.assist else 1.0
            timings["gains"] = pc() - t2
        except ForceCtlError as exc:
            return self._track_failed(chk, exc, J, twin_state, p, timings)
        return p, J, twin_state, cls, d, sigma

    def _track_failed(
        self,
        chk: TickCheck,
        exc: ForceCtlError,
        J: NDArray[np.float64] | None,
        twin_state: TwinState | None,
        p: NDArray[np.float64] | None,
        timings: dict[str, float],
    ) -> TickResult:
        """The twin, the classifier or the gain refused the tick: a latched fault naming the signal, the stop."""
        sup = self.safety
        signal = getattr(exc, "signal", getattr(exc, "parameter", "controller"))
        sup.trip(str(signal), str(exc), element=getattr(exc, "element", None), value=getattr(exc, "value", None))
        out = sup.finish(None, J)
        return self._stopped(chk.t, chk.force_norm, out, timings=timings, twin_state=twin_state, tip=p)

    def _admittance(
        self, chk: TickCheck, J: NDArray[np.float64], twin_state: TwinState | None, sigma: float, resolve: bool = False
    ) -> NDArray[np.float64]:
        """Stage 4: the fixtures' rows and the admittance QP within the safety window (raises SolverError).

        ``resolve``: the compiled tick's solve did not solve with these rows:
        :meth:`AdmittanceSolver.resolve <forcectl.admittance.AdmittanceSolver.resolve>`, the rest of ``solve``.
        """
        A = b = None
        if self.fixtures is not None and twin_state is not None:
            found = self.fixtures.rows(twin_state, J, chk.F_T)
            if found is not None:
                A, b = found
        q, F_H = chk.q, chk.F_H
        assert q is not None and F_H is not None  # a proceeding tick has them
        solve = self.solver.resolve if resolve else self.solver.solve
        return solve(q, F_H, sigma, self.dt, dq_lower=chk.dq_lower, dq_upper=chk.dq_upper, J=J, A_ineq=A, b_ineq=b)
