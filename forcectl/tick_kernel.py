"""The controller's tick as one compiled call: kinematics, twin, gain, solve and safety finish.

:func:`fused_tick` composes the documented kernel entry point of each concept,
in the order of :meth:`forcectl.controller.SituationalAwareController.step`,
on a tick the safety check let proceed:

1. kinematics: the tool-tip pose and Jacobian at the checked q
   (``frame_jacobian_kernel`` with :meth:`RobotModel.kernel_tables
   <forcectl.admittance.RobotModel.kernel_tables>`);
2. the digital twin: transform, fields, burr footprint, contact rule and
   classification (:func:`forcectl.twin.twin_kernel.twin_tick` with
   :attr:`DigitalTwin.tick_kernel_state <forcectl.twin.DigitalTwin.tick_kernel_state>`);
3. the gain: :func:`forcectl.gains.gain_step` on the schedule's record, with
   U of the operating structure (:func:`forcectl.classifier.threshold_of`);
4. the virtual fixtures' rows where one can act (:func:`forcectl.admittance.fixtures.fixtures_may_apply`,
   then :func:`forcectl.admittance.fixtures.fixtures_tick` on
   :attr:`VirtualFixtures.kernel_state <forcectl.admittance.VirtualFixtures.kernel_state>`
   and the twin's fields, the three arrays after the twin's record in
   :attr:`DigitalTwin.tick_kernel_state <forcectl.twin.DigitalTwin.tick_kernel_state>`);
5. the admittance QP within the safety window, with the fixtures' rows
   (``admittance_kernel`` on :attr:`AdmittanceSolver.kernel_state
   <forcectl.admittance.AdmittanceSolver.kernel_state>`);
6. the safety finish: velocity and tool-tip caps, acceleration, braking, the
   ring row (:func:`forcectl.safety.command.finish_tick` with
   :meth:`SafetySupervisor.finish_kernel_args
   <forcectl.safety.SafetySupervisor.finish_kernel_args>`).

Each stage's state stays its owner's record; this module holds none. Where a
stage needs Python (the twin's field refresh, a solver failure, a refused
finish; the fixture rows only beyond the kernel's mask of fixtures) the kernel stops after the stage before it and returns a
:class:`TickStatus` that tells the controller where to go on from, with the
stages' own Python methods; every value computed so far is in the results
and the output arrays, and no stage after it has run. So a tick gives the
same values whichever way it ends.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any

import numpy as np

from ._jit import njit
from .admittance._chain import frame_jacobian_kernel
from .admittance._qp import admittance_kernel
from .admittance.fixtures import fixtures_may_apply, fixtures_tick
from .classifier import threshold_of
from .gains import gain_regime, gain_step
from .safety.command import finish_tick
from .safety.tick import check_tick, proceeds_unreported
from .twin.twin_kernel import twin_tick

__all__ = ["TickStatus", "checked_tick", "fused_tick", "tick_outputs"]


class TickStatus(IntEnum):
    """How :func:`fused_tick` ended: done, or the stage the controller goes on from in Python."""

    #: Every stage ran: ``dq`` is the limited command, the finish's flags are in the result.
    DONE = 0
    #: The kinematics refused q (non-finite): nothing else ran.
    KINEMATICS = 1
    #: The twin's refresh is due and bone is dirty: the twin's state is built in Python
    #: (it refreshes the fields and classifies); gain, fixtures, solve and finish follow there.
    TWIN_REFRESH = 2
    #: The gain schedule refused the tick (its time is ahead, or U is not > C): its update raises in Python.
    GAIN = 3
    #: A fixture may act and there are more fixtures than the kernel reports
    #: (:data:`~forcectl.admittance.fixtures.MASK_FIXTURES`): the rows are built
    #: in Python, then the solve and the finish. (Otherwise the rows are built here.)
    FIXTURES = 4
    #: The compiled solve did not solve (its code is in the result): the solver's
    #: validated path goes on in Python, with the fixtures' rows again, then the finish.
    SOLVE = 5
    #: ``finish_tick`` refused the solution (non-finite) or sigma is not > 0: the
    #: supervisor's finish goes on in Python (nothing was changed).
    FINISH = 6
    #: (:func:`checked_tick` only) the safety check ran and does not let the tick go on
    #: unreported: the supervisor's Python part decides (a stop, or the reporting path);
    #: nothing after the check ran.
    CHECK = 7


@njit
def tick_outputs(block: Any, nv: int) -> tuple[Any, Any, Any]:
    """The tick's three outputs in their one ``block`` (3 + n + 6 + nv,): ``(p, out, dq)``, views.

    ``p`` (3,): the tool tip [m]; ``out`` (n + 6,): the twin's output (see
    :func:`~forcectl.twin.twin_kernel.twin_tick`); ``dq`` (nv,): the limited
    command [unit/s]. One block per tick, written by this tick's call only:
    the caller hands out read-only views of it after the call (one kernel
    argument instead of three; the compiled tick's blocks are the rows of a
    write-once chunk, see :class:`~forcectl.compiled_tick.CompiledTick`).
    """
    m = block.size - nv
    return block[:3], block[3:m], block[m:]


@njit
def fused_tick(inputs: Any, state: Any, safety: Any, outputs: Any) -> tuple[int, Any, float, int, int, Any]:
    """One proceeding tick: stages 1-6 of the module docstring, stopping where Python must go on.

    Args:
        inputs: ``(t, q, F_H, F_T, F, dt, dq_lower, dq_upper, assist, mode,
            refresh_due)``: the checked tick's time [s], joint positions (nq,),
            hand wrench (6,) [N, N*m], tissue force (3,) [N] and |F_T| [N]
            (finite, >= 0), the control period [s], the safety window (nv,)
            [unit/s], whether sigma follows the schedule (else 1.0; the
            schedule still runs), and the twin's ``mode`` and ``refresh_due``
            (from :meth:`DigitalTwin.begin_tick`).
        state: ``(kinematics, twin, rules, gain, fixtures, solver)``, each from
            its owner's accessor: the model's :meth:`kernel_tables` ``(tab, G,
            row)``, :attr:`DigitalTwin.tick_kernel_state`, the twin's
            classifier's rules (``classifier.kernel_state.rules``, for U),
            :attr:`GainSchedule.kernel_state`, :attr:`VirtualFixtures.kernel_state`
            (empty without fixtures) and :attr:`AdmittanceSolver.kernel_state`.
        safety: ``(S, ring, head)`` from :meth:`SafetySupervisor.finish_kernel_args`.
        outputs: ``(block, R, J, dq_des)``: the tick's outputs (:func:`tick_outputs`:
            the tip (3,) [m], the twin's ``out`` (n + 6,: distances, the tip in the
            patient frame, the normal) and the limited command (nv,) [unit/s]),
            then scratch: the tip's rotation (3, 3), its Jacobian (6, nv) and the
            solution (nv,) [unit/s].

    Returns:
        ``(status, twin, sigma, regime, code, fixtures)``: the :class:`TickStatus` (its
        value: a plain int, which numba returns without a Python call), the
        twin kernel's result (:data:`~forcectl.twin.twin_kernel.TwinTickResult`,
        meaningless with ``KINEMATICS``), sigma and the
        :class:`~forcectl.gains.GainCode` (NaN and -1 before the gain ran),
        the finish's limit flags (``DONE``), the solver's failure code
        (``SOLVE``) or 0, and ``(active, feed)`` of the fixtures' rows for
        :meth:`VirtualFixtures.found <forcectl.admittance.VirtualFixtures.found>`
        (``(0, -1)``, none, before the fixtures' stage and when no fixture acts).
    """
    t, q, F_H, F_T, F, dt, dq_lower, dq_upper, assist, mode, refresh_due = inputs
    kinematics, twin_state, rules, gain, fixtures, solver = state
    tab, G, row = kinematics
    S, ring, head = safety
    block, R, J, dq_des = outputs
    p, out, dq = tick_outputs(block, dq_des.size)
    found = (0, 0, 0, 0, -1, -1, np.nan, 0, 0, False)
    acting = (0, -1)  # the fixtures' (active, feed): none
    if not frame_jacobian_kernel(q, tab, G, row, p, R, J):
        return TickStatus.KINEMATICS.value, found, np.nan, -1, 0, acting
    found = twin_tick(p[0], p[1], p[2], mode, F, refresh_due, out, *twin_state)
    if refresh_due and found[9]:  # refreshed and classified in Python
        return TickStatus.TWIN_REFRESH.value, found, np.nan, -1, 0, acting
    sigma_sched = gain_step(gain, F, threshold_of(found[4], rules), t)
    if sigma_sched != sigma_sched:  # NaN: refused, nothing changed
        return TickStatus.GAIN.value, found, np.nan, -1, 0, acting
    regime = gain_regime(gain)
    sigma = sigma_sched if assist else 1.0
    n = out.size - 6
    if fixtures_may_apply(out[:n], fixtures):
        fields = (twin_state[1], twin_state[2], twin_state[3])  # the fields' kernel state, after the twin's record
        m, A, b, active, feed = fixtures_tick(out[:n], out[n : n + 3], F_T, F, J, fixtures, fields)
        if m < 0:  # more fixtures than the kernel reports: the rows are Python's
            return TickStatus.FIXTURES.value, found, sigma, regime, 0, acting
        acting = (active, feed)
        if m > 0:
            code, _ = admittance_kernel(q, J, F_H, sigma, dt, dq_lower, dq_upper, solver, dq_des, True, A[:m], b[:m])
        else:
            code, _ = admittance_kernel(q, J, F_H, sigma, dt, dq_lower, dq_upper, solver, dq_des, True, None, None)
    else:
        code, _ = admittance_kernel(q, J, F_H, sigma, dt, dq_lower, dq_upper, solver, dq_des, True, None, None)
    if code != 0:
        return TickStatus.SOLVE.value, found, sigma, regime, code, acting
    if not sigma > 0.0:
        return TickStatus.FINISH.value, found, sigma, regime, 0, acting
    flags = finish_tick(dq_des, J, dq, S, ring, head, sigma)
    if flags < 0:
        return TickStatus.FINISH.value, found, sigma, regime, 0, acting
    return TickStatus.DONE.value, found, sigma, regime, flags, acting


@njit
def checked_tick(
    check: Any, inputs: Any, state: Any, finish: Any, outputs: Any
) -> tuple[int, Any, float, int, int, Any, int, float]:
    """The whole tick in one call: the safety check, then :func:`fused_tick` where the check lets it go on.

    Args:
        check: ``(t, inputs, samples, S, sensors, window)`` for
            :func:`~forcectl.safety.tick.check_tick`, from
            :meth:`SafetySupervisor.tick_kernel_args
            <forcectl.safety.SafetySupervisor.tick_kernel_args>` (``inputs`` is
            ``(q, F_H, F_T, valid, want_window)``, ``window`` the supervisor's
            ``(lower, upper)`` arrays that receive the command window).
        inputs: ``(dt, assist, mode, refresh_due, go_on)``: the control period
            [s], whether sigma follows the schedule, the twin's ``mode`` and
            ``refresh_due`` (:meth:`DigitalTwin.begin_tick`), and whether the
            supervisor lets the kernel go on after an unreported check (from
            ``tick_kernel_args``; False: only the check runs).
        state: as :func:`fused_tick`'s.
        finish: ``(ring, head)``, the rest of the finish's arguments from ``tick_kernel_args``.
        outputs: as :func:`fused_tick`'s.

    Returns:
        ``(status, twin, sigma, regime, code, fixtures, check_code, force_norm)``: the
        first six as :func:`fused_tick`'s, with ``TickStatus.CHECK`` when only
        the check ran (then the rest of the tick is Python's, see
        ``SafetySupervisor.checked``), then ``check_tick``'s own result (its
        :class:`~forcectl.safety.tick.CheckFlag` bits and |F_T| [N]).
    """
    t, check_inputs, samples, S, sensors, window = check
    dt, assist, mode, refresh_due, go_on = inputs
    q, F_H, F_T = check_inputs[0], check_inputs[1], check_inputs[2]
    code, F = check_tick(t, check_inputs, samples, S, sensors, window)
    if not (go_on and proceeds_unreported(code) and 0.0 <= F < np.inf):
        found = (0, 0, 0, 0, -1, -1, np.nan, 0, 0, False)
        return TickStatus.CHECK.value, found, np.nan, -1, 0, (0, -1), code, F
    ring, head = finish
    status, found, sigma, regime, flags, acting = fused_tick(
        (t, q, F_H, F_T, F, dt, window[0], window[1], assist, mode, refresh_due), state, (S, ring, head), outputs
    )
    return status, found, sigma, regime, flags, acting, code, F
