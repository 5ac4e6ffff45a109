"""The controller's tick with a twin as one compiled call: :class:`CompiledTick`, the Python around :mod:`forcectl.tick_kernel`.

A :class:`CompiledTick` is built from the parts of one
:class:`~forcectl.controller.SituationalAwareController` (robot model, twin,
gain schedule, solver, fixtures, safety supervisor) when they can run a tick
in one compiled call: a digital twin, a compiled robot model and the
``"boxqp"`` solver. It holds what the call needs besides the tick's inputs:
the kernel's state argument, gathered once from the owners' documented
accessors (the arrays are the owners' own, shared), and the scratch arrays
for the rotation, the Jacobian and the solution. Per tick it

1. splits the supervisor's check around the call
   (:meth:`SafetySupervisor.tick_kernel_args
   <forcectl.safety.SafetySupervisor.tick_kernel_args>`), starts the twin's
   update (:meth:`DigitalTwin.begin_tick
   <forcectl.twin.DigitalTwin.begin_tick>`) and makes the call
   (:func:`~forcectl.tick_kernel.checked_tick`; after a check that took
   Python's reporting path, :func:`~forcectl.tick_kernel.fused_tick` alone),
   each through its :class:`~forcectl._jit.KernelEntry`: the state and the
   outputs are this object's own, so only the tick's inputs are typed per call;
2. lets each concept build its own result from what the kernel wrote: the
   twin's tick (:meth:`DigitalTwin.tick_view
   <forcectl.twin.DigitalTwin.tick_view>`, a
   :class:`~forcectl.twin.state.TwinTick` that builds the
   :class:`~forcectl.twin.TwinState` when asked; :meth:`DigitalTwin.tick_state
   <forcectl.twin.DigitalTwin.tick_state>` on the handover paths), the
   supervisor's next state (:meth:`SafetySupervisor.finished_tick
   <forcectl.safety.SafetySupervisor.finished_tick>`, or ``checked`` /
   ``finished``), the fixtures' active rows (:meth:`VirtualFixtures.found
   <forcectl.admittance.VirtualFixtures.found>`);
3. returns the tick's :class:`~forcectl.tick_result.TickResult` when the
   kernel finished it (:attr:`TickStatus.DONE
   <forcectl.tick_kernel.TickStatus.DONE>`, the common tick: its arrays and
   classification are its :class:`KernelOutputs`, read from the tick's
   read-only output block when asked), else a :class:`Handover`: the status
   the kernel stopped at and what it computed, from which the controller's
   stage methods go on (:meth:`SituationalAwareController._go_on
   <forcectl.controller.SituationalAwareController._go_on>`), so a tick's
   values are the ones the controller computes stage by stage.

The output blocks are the rows of a write-once chunk (:meth:`CompiledTick._next_block`).
The order of the stages is the controller's and the kernel's; this module
only moves values between them and their owners.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._jit import KernelEntry
from .errors import ForceCtlError
from .gains import REGIMES
from .tick_kernel import TickStatus, checked_tick, fused_tick, tick_outputs
from .tick_result import TickResult

if TYPE_CHECKING:
    from .admittance import AdmittanceSolver, RobotModel
    from .admittance.fixtures import VirtualFixtures
    from .gains import GainSchedule
    from .safety import SafetySupervisor
    from .safety.supervisor import TickCheck
    from .twin import DigitalTwin, TwinState
    from .twin.state import TwinTick

__all__ = ["CompiledTick", "Handover", "KernelOutputs", "force_part"]

_WRENCH = (6,)
_NO_FIXTURES = np.zeros(0, dtype=np.uint8)  # the fused tick's fixture records without fixtures
_DONE = TickStatus.DONE.value
_CHECK = TickStatus.CHECK.value
_KINEMATICS = TickStatus.KINEMATICS.value
_FIXTURES_RAN = (TickStatus.SOLVE.value, TickStatus.FINISH.value)  # the kernel ran the fixtures' stage
_asarray, _F64 = np.asarray, np.float64
_CHUNK = 64  # output blocks allocated at once (CompiledTick._next_block)
_NO_BLOCK = np.empty((0, 0))  # no chunk yet
_outputs_of = getattr(tick_outputs, "py_func", tick_outputs)  # the same views from Python (plain slices)


def force_part(F_T: ArrayLike) -> Any:
    """F_T as the safety check takes it: a float64 array, a 6-vector's force part; as given when not convertible."""
    try:
        ft: Any = _asarray(F_T, _F64)  # the dtype positional: a keyword costs the tick a tenth of a microsecond
    except (TypeError, ValueError):
        return F_T  # the safety check reports it
    return ft[:3] if ft.shape == _WRENCH else ft


class Handover(NamedTuple):
    """Where a compiled call stopped (not ``DONE``) and what it computed, for the controller's stage methods.

    Attributes:
        status: The :class:`~forcectl.tick_kernel.TickStatus` value the kernel returned.
        chk: The supervisor's :class:`~forcectl.safety.supervisor.TickCheck` of the tick.
        timings: The tick's timings so far [s] (see :attr:`TickResult.timings`).
        twin_state: The twin's state (None with ``CHECK`` and ``KINEMATICS``, or when
            the twin's refresh refused the tick: then ``error``).
        error: The twin's refusal, or None.
        tip: Tool-tip position (3,) [m] (read-only) once the kinematics ran.
        J: Tool-tip Jacobian (6, nv) [m/unit] at the checked q (this object's scratch).
        dq_des: The compiled solve's solution (nv,) [unit/s] (with ``FINISH``; scratch).
        sigma: The gain [-] once the gain ran in the kernel (NaN before).
    """

    status: int
    chk: TickCheck
    timings: dict[str, float]
    twin_state: TwinState | None = None
    error: ForceCtlError | None = None
    tip: NDArray[np.float64] | None = None
    J: NDArray[np.float64] | None = None
    dq_des: NDArray[np.float64] | None = None
    sigma: float = math.nan


class KernelOutputs:
    """The outputs of a tick the compiled call finished, read from its output block on first access (a :class:`~forcectl.tick_result.TickOutputs`).

    The block (:func:`~forcectl.tick_kernel.tick_outputs`) is read-only once
    the call returned, and the twin's part is the tick's :class:`TwinTick`,
    fixed when the tick ran: every attribute is the tick's, whenever it is read.

    Args:
        block: The tick's output block (3 + n + 6 + nv,), read-only.
        dq: Its command part (nv,) [unit/s].
        twin: The twin's tick (:meth:`DigitalTwin.tick_view <forcectl.twin.DigitalTwin.tick_view>`).
    """

    __slots__ = ("_block", "_twin", "dq")

    def __init__(self, block: NDArray[np.float64], dq: NDArray[np.float64], twin: TwinTick):
        self._block = block
        self.dq = dq
        self._twin = twin

    @property
    def tip(self) -> NDArray[np.float64]:
        """Tool-tip position in the robot base frame (3,) [m], read-only."""
        return self._block[:3]

    @property
    def distances(self) -> NDArray[np.float64]:
        """The twin's distances (n,) [m], read-only."""
        return self._twin.distances

    @property
    def twin(self) -> TwinState:
        """The twin's state of the tick."""
        return self._twin.state

    @property
    def tip_patient(self) -> NDArray[np.float64]:
        """The burr centre in the patient frame (3,) [m], read-only (the twin state's, without building it)."""
        return self._twin.tip_patient

    @property
    def operating(self) -> str | None:
        """The operating structure's name, or None."""
        return self._twin.operating[0]

    @property
    def U(self) -> float:
        """Force threshold in force [N]."""
        return self._twin.operating[1]

    @property
    def safety_limit(self) -> float:
        """U + safety margin [N]."""
        return self._twin.classification.safety_limit

    @property
    def fallback(self) -> bool:
        """Contact without an operating structure."""
        return self._twin.classification.fallback


class CompiledTick:
    """The compiled tick of one controller's parts (see the module docstring); build it with :meth:`of`.

    Args:
        model: The robot model (its :meth:`kernel_tables`).
        twin: The digital twin.
        schedule: The gain schedule.
        solver: The admittance solver (its QP solved in the kernel).
        fixtures: The virtual fixtures, or None.
        safety: The safety supervisor.
        tables: ``model.kernel_tables()``.
    """

    def __init__(
        self,
        model: RobotModel,
        twin: DigitalTwin,
        schedule: GainSchedule,
        solver: AdmittanceSolver,
        fixtures: VirtualFixtures | None,
        safety: SafetySupervisor,
        tables: tuple[NDArray[np.float64], int, int],
    ):
        self.owners = (model, twin, schedule, solver, fixtures, safety)
        self.twin, self.fixtures, self.safety = twin, fixtures, safety
        #: the kernels' ``state``: (kinematics, twin, rules, gain, fixtures, solver), see ``fused_tick``
        self.state = (
            tables,
            twin.tick_kernel_state,
            twin.classifier.kernel_state.rules,
            schedule.kernel_state,
            _NO_FIXTURES if fixtures is None else fixtures.kernel_state,
            solver.kernel_state,
        )
        nv = int(model.nv)
        self._nv, self._n_block = nv, 3 + len(twin.names) + 6 + nv
        self._m = self._n_block - nv  # where the command starts in the block
        #: R (3, 3), J (6, nv), dq_des (nv,): written by the kernel, never handed out past the tick
        self._scratch = (np.empty((3, 3)), np.empty((6, nv)), np.empty(nv))
        #: the ticks' output blocks: rows of a write-once chunk (see _next_block)
        self._blocks: tuple[NDArray[np.float64], NDArray[np.float64]] = (_NO_BLOCK, _NO_BLOCK)
        self._next_row = 0
        # the kernels' entry points: the state and the outputs are this object's own (their types never
        # change), so only what the call gets from the supervisor and the controller is typed per call
        # (see KernelEntry)
        self._checked, self._fused = KernelEntry(checked_tick), KernelEntry(fused_tick)

    @classmethod
    def of(
        cls,
        model: RobotModel,
        twin: DigitalTwin | None,
        schedule: GainSchedule,
        solver: AdmittanceSolver,
        fixtures: VirtualFixtures | None,
        safety: SafetySupervisor,
    ) -> CompiledTick | None:
        """The compiled tick of these parts, or None when they cannot run one (no twin, kinematics or boxqp solve)."""
        tables = model.kernel_tables()
        if twin is None or tables is None or not solver.solves_in_kernel:
            return None
        return cls(model, twin, schedule, solver, fixtures, safety, tables)

    def __getstate__(self) -> dict[str, Any]:
        """A copy (or pickle) starts a chunk of its own: two views of one chunk would be copied apart."""
        state = self.__dict__.copy()
        state["_blocks"], state["_next_row"] = (_NO_BLOCK, _NO_BLOCK), 0
        return state

    def _next_block(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """This tick's output block (:func:`~forcectl.tick_kernel.tick_outputs`): ``(writable, read-only)`` views.

        One row of a chunk of :data:`_CHUNK` rows, each written by one tick's
        kernel call only, the kernel through the writable view, everyone else
        through the read-only one: the tick's outputs are read-only without a
        flag set per tick and one allocation serves many ticks; the chunk
        lives as long as a result holds one of its rows.
        """
        k = self._next_row
        rows, frozen = self._blocks
        if k >= len(rows):
            rows = np.empty((_CHUNK, self._n_block))
            frozen = rows.view()
            frozen.setflags(write=False)
            self._blocks = rows, frozen
            k = 0
        self._next_row = k + 1
        return rows[k], frozen[k]

    def whole_tick(
        self,
        t: float,
        q: ArrayLike,
        F_H: ArrayLike,
        F_T: ArrayLike,
        samples: Any,
        drill_on: bool,
        dt: float,
        assist: bool,
        t0: float,
    ) -> TickResult | Handover:
        """The safety check and stages 5-9 in one call (:func:`~forcectl.tick_kernel.checked_tick`).

        Where the check does not let the kernel go on (``TickStatus.CHECK``: a
        stop, a finding to report), or q, F_H or F_T is not an array of its
        shape (the check is then its own call, :meth:`SafetySupervisor.check`),
        the handover carries the check and nothing else ran. ``t0``: the
        tick's start [s, ``time.perf_counter``].
        """
        twin, sup, pc = self.twin, self.safety, time.perf_counter
        args = sup.tick_kernel_args(t, q, F_H, force_part(F_T), samples=samples)
        if args is None:  # an input is not an array of its shape: the check converts and reports each
            chk = sup.check(t, q, F_H, force_part(F_T), None, samples=samples)
            return Handover(_CHECK, chk, {"safety": pc() - t0})
        check, finish, go_on = args
        mode, refresh_due = 1, False
        try:
            mode, refresh_due = twin.begin_tick(t, drill_on=drill_on)
        except ForceCtlError:  # only the check runs; the twin's update refuses t again and the tick reports it
            go_on = False
        R, J, dq_des = self._scratch
        block, frozen = self._next_block()
        inputs = (dt, assist, mode, refresh_due, go_on)
        t1 = pc()
        # the key: the arrays that come from the caller (q, F_H, F_T and the samples); every other array is
        # the supervisor's or this object's own, of types fixed at construction, and the scalars' numba
        # types are fixed by the Python types the supervisor and the twin give them
        status, found, sigma, regime, code, acting, check_code, F = self._checked(
            (check[1], check[2]), check, inputs, self.state, finish, (block, R, J, dq_des)
        )
        block = frozen
        if status == _DONE:  # the common tick: its TickResult, reading the block when asked
            t_f = float(t)  # the tick's time as the check took it
            m = self._m
            try:
                view = twin.tick_view(block[3:m], found, F, t_f, refresh_due)
            except ForceCtlError as exc:  # the refresh refused: as the twin's update would have
                return Handover(_DONE, sup.checked(check_code, F), {"safety": t1 - t0}, error=exc)
            dq = block[m:]
            _, report = sup.finished_tick(check_code, dq, code)
            if self.fixtures is not None:
                self.fixtures.found(*acting)  # the fixtures whose rows the kernel's solve had
            outputs = KernelOutputs(block, dq, view)
            t2 = pc()  # one reading for "tick" (the call and what Python made of it) and "total"
            spent = {"safety": t1 - t0, "tick": t2 - t1, "total": t2 - t0}
            # positional, the order of the fields (as TickResult.commanded, with the outputs read when asked)
            return TickResult(t_f, sigma, REGIMES[regime], F, outputs, None, False, None, spent, True, False, report)
        timings: dict[str, float] = {"safety": t1 - t0}
        p, out, dq = _outputs_of(block, self._nv)
        chk = sup.checked(check_code, F)
        if status == _CHECK:  # nothing after the check ran
            timings["safety"] = pc() - t0
            return Handover(_CHECK, chk, timings)
        return self._go_on(
            chk, status, (found, sigma, regime, code, acting), (p, J, out, dq_des, dq), refresh_due, timings, t0, t1
        )

    def after_check(
        self, chk: TickCheck, drill_on: bool, dt: float, assist: bool, timings: dict[str, float], t0: float
    ) -> TickResult | Handover | None:
        """Stages 5-9 in one call (:func:`~forcectl.tick_kernel.fused_tick`) after a proceeding check in Python.

        The tick of a check that reported something or was its own call (see
        :meth:`whole_tick`). None: the call cannot run this tick (the
        supervisor has no finish to hand out, |F_T| is not finite, or the twin
        refuses the tick's time): every stage goes on through its Python method.
        """
        twin, sup, pc = self.twin, self.safety, time.perf_counter
        finish = sup.finish_kernel_args()
        t, F = chk.t, chk.force_norm
        if finish is None or not 0.0 <= F < math.inf:
            return None
        try:
            mode, refresh_due = twin.begin_tick(t, drill_on=drill_on)
        except ForceCtlError:  # the twin's update refuses it again and the tick reports it
            return None
        R, J, dq_des = self._scratch
        block, frozen = self._next_block()
        inputs = (t, chk.q, chk.F_H, chk.F_T, F, dt, chk.dq_lower, chk.dq_upper, assist, mode, refresh_due)
        t1 = pc()
        status, found, sigma, regime, code, acting = self._fused(
            (inputs, finish), inputs, self.state, finish, (block, R, J, dq_des)
        )
        block = frozen
        p, out, dq = _outputs_of(block, self._nv)
        if status == _KINEMATICS:  # nothing ran (q is finite here: not reached)
            return None
        return self._go_on(
            chk, status, (found, sigma, regime, code, acting), (p, J, out, dq_des, dq), refresh_due, timings, t0, t1
        )

    def _go_on(
        self,
        chk: TickCheck,
        status: int,
        result: tuple[Any, float, int, int, tuple[int, int]],
        outputs: tuple[NDArray[np.float64], ...],
        refresh_due: bool,
        timings: dict[str, float],
        t0: float,
        t1: float,
    ) -> TickResult | Handover:
        """After a call that ran the twin: its state, then the tick's result (``DONE``) or the handover.

        ``result``: the kernel's ``(twin, sigma, regime, code, fixtures)``; ``outputs``:
        ``(p, J, out, dq_des, dq)`` as it wrote them; ``t0``, ``t1``: the
        tick's start and the call's [s, ``time.perf_counter``].
        """
        twin, sup, fixtures = self.twin, self.safety, self.fixtures
        found, sigma, regime, code, acting = result
        p, J, out, dq_des, dq = outputs
        t, F = chk.t, chk.force_norm
        try:
            twin_state = twin.tick_state(out, found, F, t, refresh_due)
        except ForceCtlError as exc:  # the refresh refused: as the twin's update would have
            return Handover(status, chk, timings, error=exc)
        timings["tick"] = time.perf_counter() - t1
        if status == _DONE:
            finished = sup.finished(dq, code)
            command = (t, F, finished.dq, finished.drill_enabled, finished.report)
            return self._commanded(command, sigma, regime, acting, twin_state, p, timings, t0, None)
        if fixtures is not None and status in _FIXTURES_RAN:
            fixtures.found(*acting)  # the fixtures the kernel's rows had (SOLVE: Python builds them again)
        return Handover(status, chk, timings, twin_state, None, p, J, dq_des, sigma)

    def _commanded(
        self,
        command: tuple[float, float, NDArray[np.float64], bool, str],
        sigma: float,
        regime: int,
        acting: tuple[int, int],
        twin_state: TwinState,
        p: NDArray[np.float64],
        timings: dict[str, float],
        t0: float,
        t1: float | None,
    ) -> TickResult:
        """The :class:`TickResult` of a tick the kernel finished.

        ``command``: ``(t, force_norm, dq, drill_enabled, report)``, the first
        five arguments of :meth:`TickResult.commanded`; ``acting``: the kernel's
        ``(active, feed)`` of the fixtures' rows; ``t1``: the call's start [s,
        ``time.perf_counter``], None when the tick's "tick" timing is in.
        """
        pc = time.perf_counter
        if t1 is not None:
            timings["tick"] = pc() - t1
        if self.fixtures is not None:
            self.fixtures.found(*acting)  # the fixtures whose rows the kernel's solve had
        cls = twin_state.classification
        res = TickResult.commanded(*command, sigma, REGIMES[regime], cls, twin_state.distances, twin_state, p, timings)
        timings["total"] = pc() - t0
        return res
