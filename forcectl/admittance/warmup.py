"""Loading the kernels of the admittance's rare paths before the first tick: :func:`warm_resolve`, :func:`warm_fixture_rows`.

The common tick solves in the compiled tick's own call; a tick whose compiled
solve did not solve (rows that cannot all hold, a box the window empties)
goes on through :meth:`AdmittanceSolver.resolve
<forcectl.admittance.AdmittanceSolver.resolve>` with the fixtures' rows again
(:meth:`VirtualFixtures.rows <forcectl.admittance.fixtures.VirtualFixtures.rows>`).
Their kernels (the validated build, the rows' QP, the least-violation
relaxation, the rows' kernel) are loaded from numba's disk cache on their
first call, which would otherwise be the first such tick of a session. The
controller calls both functions when it engages (:meth:`SituationalAwareController.engage
<forcectl.controller.SituationalAwareController.engage>`).

Neither changes its argument: the solves run on a copy of the solver (its
warm start and last result stay), the rows kernel writes only scratch arrays.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from numpy.typing import NDArray

from ..errors import ForceCtlError
from .fixtures import VirtualFixtures, fixture_rows_kernel, fixtures_may_apply
from .solver import AdmittanceSolver

__all__ = ["warm_fixture_rows", "warm_resolve"]


def _windows(nv: int) -> tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]:
    """An open command window (nv,) [unit/s], writable and read-only (each its own compiled variant)."""
    lo, hi = np.full(nv, -math.inf), np.full(nv, math.inf)
    lo_ro, hi_ro = lo.copy(), hi.copy()
    lo_ro.setflags(write=False)  # the safety layer hands its window out read-only
    hi_ro.setflags(write=False)
    return (lo, hi), (lo_ro, hi_ro)


def warm_resolve(solver: AdmittanceSolver, q: NDArray[np.float64], dt: float) -> None:
    """Run :meth:`AdmittanceSolver.resolve` with rows (binding, then contradictory) on a copy of ``solver``.

    Only for a solver that solves in the compiled tick (:attr:`AdmittanceSolver.solves_in_kernel
    <forcectl.admittance.AdmittanceSolver.solves_in_kernel>`, the ``"boxqp"`` backend): the
    tick of another backend solves stage by stage, and its backend (a user's, say) need
    not be copyable; nothing is done for it.

    Args:
        solver: The solver whose kernels to load (not changed).
        q: A configuration (nq,) within the joint limits [unit], e.g. the one engaged at.
        dt: The control period [s].
    """
    if not solver.solves_in_kernel:
        return
    scratch = copy.deepcopy(solver)
    model = scratch.model
    nv = int(model.nv)
    qa = np.array(q, dtype=np.float64)
    q_ro = qa.copy()
    q_ro.setflags(write=False)  # a robot's measured q may be read-only (the simulator's is)
    J = model.jacobian(qa)
    F_H = np.zeros(6)
    F_H[0] = -5.0  # a push the first row resists [N]
    one = np.zeros((1, nv))
    one[0, 0] = 1.0
    rows = ((one, np.array([1e-3])), (np.vstack([one, -one]), np.array([1.0, 1.0])))  # binding; contradictory
    for qq in (qa, q_ro):
        for (lo, hi), (A, b) in ((w, r) for w in _windows(nv) for r in rows):
            try:
                scratch.resolve(qq, F_H, 1.0, dt, dq_lower=lo, dq_upper=hi, J=J, A_ineq=A, b_ineq=b)
            except ForceCtlError:  # refused here is refused on a tick too: the kernels are loaded either way
                pass


def warm_fixture_rows(fixtures: VirtualFixtures, tip: NDArray[np.float64], J: NDArray[np.float64]) -> None:
    """Call the fixtures' test and rows kernels once with every structure at zero distance, into scratch arrays.

    Args:
        fixtures: The fixtures whose kernel to load (not changed).
        tip: A burr centre in the patient frame (3,) [m], e.g. the one engaged at.
        J: A tool-tip Jacobian (6, nv).
    """
    nf = len(fixtures.names)
    n = len(fixtures.twin.names)
    Jm = np.array(J, dtype=np.float64)
    A, b = np.empty((nf + 1, Jm.shape[1])), np.empty(nf + 1)
    which = np.empty(nf, dtype=np.int64)
    d, p = np.zeros(n), np.array(tip, dtype=np.float64)
    d.setflags(write=False)  # as the twin's state hands them out
    p.setflags(write=False)
    fields = tuple(fixtures.twin.fields.kernel_state)
    fixtures_may_apply(d, fixtures.kernel_state)
    fixture_rows_kernel(d, p, np.zeros(3), True, Jm, fixtures.kernel_state, fields, A, b, which)
