"""The admittance solver's named state: its record dtype and the layout of its state bytes.

:class:`~forcectl.admittance.AdmittanceSolver` keeps everything its compiled
kernel reads and writes in one ``uint8`` array, the bytes of ten named
*sections* laid end to end (each starting on an 8-byte boundary).
:func:`solver_sections` views them; the kernel
(:func:`forcectl.admittance._qp.admittance_kernel`) starts with it and the
solver's Python code calls the same function (its ``py_func``), so the layout
is defined once:

================  =====================  ====================================================
section           records / dtype        what
================  =====================  ====================================================
``solver``        1 :data:`SOLVER_DTYPE`  nv, the weights, gains and damping, this tick's target
``q_upper``       nv float64             joint position upper limits [m or rad]
``q_lower``       nv float64             joint position lower limits [m or rad]
``velocity``      nv float64             joint velocity limits [m/s or rad/s]
``q_index``       nv int64               the position of each velocity coordinate in q (-1: none)
``H``             nv x nv float64        the QP's Hessian ``J' W^2 J + damping I`` (row-major)
``f``             nv float64             the QP's linear term ``(W^2 J)' target``
``lower``         nv float64             the box's lower bound [m/s or rad/s]
``upper``         nv float64             the box's upper bound [m/s or rad/s]
``warm_start``    2 x nv float64         the box solver's warm start: row 0 the last active
                                         set (-1 lower, +1 upper, 0 free), row 1 the last dq
================  =====================  ====================================================

The first four sections are the robot's joint limits and never change after
construction; ``H`` to ``upper`` are rewritten by every build; ``warm_start``
carries from one solve to the next (the ``"boxqp"`` backend, which the solver
fuses with the build; other backends keep their own warm start).

The state travels as one plain array (numba types a plain array argument on
its fast path, see :mod:`forcectl._records`), so a tick is one kernel call
with one state argument, and a copy or a pickle of a solver carries its whole
state: there is no view to re-point. Why one array of sections and what a
change must keep: ``docs/design/solver-state.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["SOLVER_DTYPE", "new_solver_state", "solver_sections", "state_size"]

#: The solver's constants and this tick's target (one record).
#:
#: ``nv``: joints (velocity coordinates); ``damping``: the QP's damping [same
#: units as ``W^2 G^2 F^2`` per (unit/s)^2]; ``w2`` (6): the squared weights
#: ``W^2`` of the twist's rows (linear first); ``neg_gain`` (6): ``-G``, the
#: admittance gains with a minus sign [m/(s*N)] x 3, [rad/(s*N*m)] x 3;
#: ``target`` (6): ``-(sigma G F_H)`` of the last build [m/s] x 3, [rad/s] x 3.
SOLVER_DTYPE = np.dtype(
    [
        ("nv", np.int64),
        ("damping", np.float64),
        ("w2", np.float64, (6,)),
        ("neg_gain", np.float64, (6,)),
        ("target", np.float64, (6,)),
    ],
    align=True,
)

_SOLVER_SIZE = SOLVER_DTYPE.itemsize
_HEAD = (_SOLVER_SIZE + 7) // 8 * 8  # the first section after the record (8-byte aligned)


def state_size(nv: int) -> int:
    """Bytes of the state of a solver with ``nv`` joints (ten sections, each 8-byte aligned)."""
    return _HEAD + 8 * (nv * nv + 9 * nv)


@njit
def solver_sections(state: NDArray[np.uint8]) -> tuple[Any, ...]:
    """The ten named sections of a solver's state bytes (views; their order is the module docstring's).

    Returns:
        ``(solver, q_upper, q_lower, velocity, q_index, H, f, lower, upper,
        warm_start)``: ``solver`` is a one-record array (its
        record is ``solver[0]``), ``H`` is (nv, nv) and ``warm_start`` (2, nv).
    """
    solver = state[:_SOLVER_SIZE].view(SOLVER_DTYPE)
    nv = solver[0]["nv"]
    a = _HEAD
    b = 8 * nv
    q_upper = state[a : a + b].view(np.float64)
    q_lower = state[a + b : a + 2 * b].view(np.float64)
    velocity = state[a + 2 * b : a + 3 * b].view(np.float64)
    q_index = state[a + 3 * b : a + 4 * b].view(np.int64)
    a += 4 * b
    H = state[a : a + b * nv].view(np.float64).reshape((nv, nv))
    a += b * nv
    f = state[a : a + b].view(np.float64)
    lower = state[a + b : a + 2 * b].view(np.float64)
    upper = state[a + 2 * b : a + 3 * b].view(np.float64)
    warm_start = state[a + 3 * b : a + 5 * b].view(np.float64).reshape((2, nv))
    return solver, q_upper, q_lower, velocity, q_index, H, f, lower, upper, warm_start


def new_solver_state(
    q_upper: NDArray[np.float64],
    q_lower: NDArray[np.float64],
    velocity: NDArray[np.float64],
    q_index: NDArray[np.intp],
    w2: NDArray[np.float64],
    neg_gain: NDArray[np.float64],
    damping: float,
) -> NDArray[np.uint8]:
    """A solver's state bytes with its constants set and every workspace zeroed.

    Args:
        q_upper: Joint position upper limits (nv,) [m or rad].
        q_lower: Joint position lower limits (nv,) [m or rad].
        velocity: Joint velocity limits (nv,) [m/s or rad/s].
        q_index: Position index in q of each velocity coordinate (nv,), -1 for none.
        w2: Squared twist weights (6,).
        neg_gain: ``-G`` (6,) [m/(s*N)], [rad/(s*N*m)].
        damping: The QP's damping (>= 0).
    """
    nv = int(np.asarray(velocity).size)
    state = np.zeros(state_size(nv), dtype=np.uint8)
    solver = state[:_SOLVER_SIZE].view(SOLVER_DTYPE)
    solver["nv"] = nv
    sections = getattr(solver_sections, "py_func", solver_sections)(state)
    rec = sections[0][0]
    rec["damping"] = damping
    rec["w2"] = w2
    rec["neg_gain"] = neg_gain
    for section, values in zip(sections[1:5], (q_upper, q_lower, velocity, q_index), strict=True):
        section[:] = values
    return state
