"""Compiled kernels of the admittance QP: the joint box, the QP matrices and an exact box-QP solver.

One implementation each, used by :class:`~forcectl.admittance.JointLimits`
(``bounds_into``), :class:`~forcectl.admittance.AdmittanceSolver` (``_build`` and the
fused hot path of :meth:`~forcectl.admittance.AdmittanceSolver.solve`) and the
``"boxqp"`` backend (:class:`~forcectl.admittance.backends.BoxQPBackend`).

The admittance kernel reads and writes the solver's state bytes, whose named
sections (the joint limits, the weights and gains, H, f, the box, the warm
start) are defined in :mod:`forcectl.admittance.solver_state`.

The box solver's warm start ``state`` (2, nv): row 0 the active set of the last
solution (-1 at the lower bound, +1 at the upper, 0 free) and row 1 the last solution.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import njit
from ._rows import rows_after_box_kernel
from .solver_state import solver_sections

__all__ = [
    "BUILD_BAD_INPUT",
    "BUILD_INFEASIBLE",
    "BUILD_OK",
    "QP_ITERATION_LIMIT",
    "QP_NOT_CONVEX",
    "admittance_kernel",
    "bounds_kernel",
    "box_qp_kernel",
]

BUILD_OK = 0
BUILD_BAD_INPUT = 1  # a non-finite q, F_H or J, or a NaN / excluding infinity in the extra bounds
BUILD_INFEASIBLE = 2  # the extra bounds make the box empty for some joint
QP_NOT_CONVEX = 3  # H is not positive definite on the free variables
QP_ITERATION_LIMIT = 4
QP_NOT_FINITE = 5  # H or f overflowed (e.g. sigma * G * F_H beyond float range): no backend can solve it

_INF = math.inf


@njit
def bounds_kernel(
    q: Any, qu: Any, ql: Any, vel: Any, qidx: Any, s_up: float, s_lo: float, xl: Any, xu: Any, lower: Any, upper: Any
) -> int:
    """Joint box of one period into ``lower``/``upper``; returns -1, or the first joint where it is empty.

    ``upper = min(v, max((q_upper - q) s_up, 0), xu)`` and
    ``lower = -min(v, max((q_lower - q) s_lo, 0))`` then ``max(., xl)``, with
    ``s_up = 1/dt`` and ``s_lo = -1/dt``; ``xl``/``xu`` may be None. The empty-box
    test is made only when an extra bound is given (the joint box contains 0).
    """
    n = lower.shape[0]
    for i in range(n):
        k = int(qidx[i])
        qp = q[k] if k >= 0 else 0.0
        u = (qu[i] - qp) * s_up
        m = (ql[i] - qp) * s_lo
        if not u > 0.0:
            u = 0.0
        if not m > 0.0:
            m = 0.0
        if u > vel[i]:
            u = vel[i]
        if m > vel[i]:
            m = vel[i]
        upper[i] = u
        lower[i] = -m
    if xl is not None:
        for i in range(n):
            if xl[i] > lower[i]:
                lower[i] = xl[i]
    if xu is not None:
        for i in range(n):
            if xu[i] < upper[i]:
                upper[i] = xu[i]
    if xl is not None or xu is not None:
        for i in range(n):
            if lower[i] > upper[i]:
                return i
    return -1


@njit
def _cholesky_solve(A: Any, idx: Any, nf: int, rhs: Any, L: Any, out: Any) -> bool:
    """Solve A[F, F] y = rhs (F = idx[:nf]) by Cholesky; False when A[F, F] is not positive definite."""
    for a in range(nf):
        ia = idx[a]
        for c in range(a + 1):
            s = A[ia, idx[c]]
            for k in range(c):
                s -= L[a, k] * L[c, k]
            if a == c:
                if not s > 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, c] = s / L[c, c]
    for a in range(nf):  # forward: L z = rhs
        s = rhs[a]
        for k in range(a):
            s -= L[a, k] * out[k]
        out[a] = s / L[a, a]
    for a in range(nf - 1, -1, -1):  # backward: L' y = z
        s = out[a]
        for k in range(a + 1, nf):
            s -= L[k, a] * out[k]
        out[a] = s / L[a, a]
    return True


@njit
def box_qp_kernel(H: Any, f: Any, lo: Any, hi: Any, x: Any, state: Any) -> tuple[int, float]:
    """Exact minimiser of ``0.5 x'Hx + f'x`` on ``lo <= x <= hi`` (H symmetric positive definite).

    A primal active-set method warm-started from ``state`` (see the module
    docstring; updated on success): the start is the last solution clipped
    into the new box with the last active set where its bound is still finite.
    Each iteration fixes the active variables at their bounds and solves the
    free ones exactly (Cholesky of H restricted to them); a free solution
    outside the box is approached up to the first bound it crosses, which
    becomes active; otherwise the active bound whose gradient points inwards
    the most (beyond 1e-13 of the gradient's scale) is released, and none
    means the KKT conditions hold. x is then exactly inside the box.

    A release that is undone at once by a zero step (rounding at a degenerate
    vertex) is not repeated before the next proper step, so the method cannot cycle there.

    Returns ``(code, fval)``: code 0 and ``fval = 0.5 x'Hx + f'x`` on success,
    :data:`QP_NOT_CONVEX` or :data:`QP_ITERATION_LIMIT` with fval = nan otherwise
    (x is then meaningless and the warm start is cleared).
    """
    n = f.shape[0]
    act = np.empty(n)
    _warm_start(state, lo, hi, x, act)
    idx = np.empty(n, dtype=np.int64)
    rhs = np.empty(n)
    xs = np.empty(n)
    L = np.empty((n, n))
    max_iter = 10 * n + 50
    released = -1  # the bound released last
    skip = -1  # a bound not to release again before the next proper step
    for _it in range(max_iter):
        nf = _free_solution(H, f, x, act, idx, rhs, L, xs)
        if nf < 0:
            state[0, :] = 0.0
            state[1, :] = 0.0
            return QP_NOT_CONVEX, math.nan
        if nf > 0:
            alpha, block, side = _ratio_test(x, xs, idx, nf, lo, hi)
            if block >= 0:
                if alpha <= 0.0:
                    alpha = 0.0
                    if block == released:
                        skip = block
                else:
                    skip = -1
                released = -1
                for a in range(nf):
                    i = idx[a]
                    xi = x[i] + alpha * (xs[a] - x[i])
                    if xi < lo[i]:
                        xi = lo[i]
                    if xi > hi[i]:
                        xi = hi[i]
                    x[i] = xi
                x[block] = hi[block] if side > 0.0 else lo[block]
                act[block] = side
                continue
            for a in range(nf):
                x[idx[a]] = xs[a]
        worst = _bound_to_release(H, f, x, act, skip)
        if worst < 0:
            return 0, _keep_solution(H, f, x, act, state)
        act[worst] = 0.0
        released = worst
    state[0, :] = 0.0
    state[1, :] = 0.0
    return QP_ITERATION_LIMIT, math.nan


@njit
def _warm_start(state: Any, lo: Any, hi: Any, x: Any, act: Any) -> None:
    """The start of :func:`box_qp_kernel`: the last solution clipped into the box, its active set where still finite."""
    for i in range(x.shape[0]):
        a = state[0, i]
        if a < 0.0 and lo[i] > -_INF:
            x[i] = lo[i]
            act[i] = -1.0
        elif a > 0.0 and hi[i] < _INF:
            x[i] = hi[i]
            act[i] = 1.0
        else:
            xi = state[1, i]
            if xi < lo[i]:
                xi = lo[i]
            if xi > hi[i]:
                xi = hi[i]
            x[i] = xi
            act[i] = 0.0


@njit
def _free_solution(H: Any, f: Any, x: Any, act: Any, idx: Any, rhs: Any, L: Any, xs: Any) -> int:
    """The free variables' exact solution with the active ones at their bounds, into ``xs``.

    Returns the number nf of free variables (their indices in ``idx[:nf]``), or
    -1 when H restricted to them is not positive definite.
    """
    n = f.shape[0]
    nf = 0
    for i in range(n):
        if act[i] == 0.0:
            idx[nf] = i
            nf += 1
    if nf == 0:
        return 0
    for a in range(nf):
        i = idx[a]
        s = -f[i]
        for j in range(n):
            if act[j] != 0.0:
                s -= H[i, j] * x[j]
        rhs[a] = s
    if not _cholesky_solve(H, idx, nf, rhs, L, xs):
        return -1
    return nf


@njit
def _ratio_test(x: Any, xs: Any, idx: Any, nf: int, lo: Any, hi: Any) -> tuple[float, int, float]:
    """``(alpha, block, side)``: the step towards ``xs`` up to the first bound crossed (block -1: none is)."""
    alpha = 1.0
    block = -1
    side = 0.0
    for a in range(nf):
        i = idx[a]
        if xs[a] > hi[i]:
            t = (hi[i] - x[i]) / (xs[a] - x[i])
            if t < alpha:
                alpha, block, side = t, i, 1.0
            elif block < 0:
                block, side = i, 1.0
        elif xs[a] < lo[i]:
            t = (lo[i] - x[i]) / (xs[a] - x[i])
            if t < alpha:
                alpha, block, side = t, i, -1.0
            elif block < 0:
                block, side = i, -1.0
    return alpha, block, side


@njit
def _bound_to_release(H: Any, f: Any, x: Any, act: Any, skip: int) -> int:
    """The KKT check: the active bound whose gradient points inwards the most, or -1 when the KKT conditions hold."""
    n = f.shape[0]
    worst = -1
    worst_v = 0.0
    gscale = 0.0
    for i in range(n):
        g = f[i]
        sc = abs(f[i])
        for j in range(n):
            g += H[i, j] * x[j]
            sc += abs(H[i, j] * x[j])
        if sc > gscale:
            gscale = sc
        v = g * act[i]  # > 0: the objective decreases when x leaves this bound into the box
        if act[i] != 0.0 and i != skip and v > worst_v:
            worst_v = v
            worst = i
    if worst < 0 or worst_v <= 1e-13 * gscale:
        return -1
    return worst


@njit
def _keep_solution(H: Any, f: Any, x: Any, act: Any, state: Any) -> float:
    """``0.5 x'Hx + f'x`` of the solution, which becomes the next warm start."""
    n = f.shape[0]
    fval = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += H[i, j] * x[j]
        fval += x[i] * (0.5 * s + f[i])
        state[0, i] = act[i]
        state[1, i] = x[i]
    return fval


@njit
def _all_finite(a: Any) -> bool:
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@njit
def _extra_ok(x: Any, forbidden: float) -> bool:
    for v in x:
        if math.isnan(v) or v == forbidden:
            return False
    return True


@njit
def admittance_kernel(
    q: Any,
    J: Any,
    F: Any,
    sigma: float,
    dt: float,
    xl: Any,
    xu: Any,
    state: Any,
    x: Any,
    solve: bool,
    A_rows: Any,
    b_rows: Any,
) -> tuple[int, float]:
    """Build the admittance QP of one tick into the solver's ``state`` and, with ``solve``, solve it into ``x``.

    ``state`` is the solver's state bytes (sections in
    :mod:`forcectl.admittance.solver_state`). Checks q, F_H and J finite and the
    extra bounds free of NaN and of the excluding infinity
    (:data:`BUILD_BAD_INPUT` otherwise, nothing else done: the caller's
    validators then name the signal); the box as in :func:`bounds_kernel`
    (:data:`BUILD_INFEASIBLE` when empty); then::

        H = J' W^2 J + damping I,   target = (-G F_H) sigma,   f = (W^2 J)' target

    and with ``solve`` the box QP by :func:`box_qp_kernel` (warm start ``warm_start``),
    then, with rows ``A_rows x >= b_rows`` (``A_rows`` (m, nv) finite, ``b_rows`` without NaN or +inf,
    else :data:`BUILD_BAD_INPUT`; both None without rows), the box + rows QP from
    the box solution (:func:`forcectl.admittance._rows.rows_after_box_kernel`;
    ``ROWS_INFEASIBLE`` when the rows cannot hold). Returns ``(code, fval)``: code 0 (:data:`BUILD_OK`) and fval (nan without
    ``solve``), or the first failure's code. ``x`` (nv,) is written only with ``solve``.
    """
    if not (_all_finite(q) and _all_finite(F) and _all_finite(J)):
        return BUILD_BAD_INPUT, math.nan
    if xl is not None and not _extra_ok(xl, _INF):
        return BUILD_BAD_INPUT, math.nan
    if xu is not None and not _extra_ok(xu, -_INF):
        return BUILD_BAD_INPUT, math.nan
    if A_rows is not None and not (_all_finite(A_rows) and _extra_ok(b_rows, _INF)):
        return BUILD_BAD_INPUT, math.nan
    solver, q_upper, q_lower, velocity, q_index, H, f, lower, upper, warm = solver_sections(state)
    rec = solver[0]
    nv = f.shape[0]
    bad = bounds_kernel(q, q_upper, q_lower, velocity, q_index, 1.0 / dt, -1.0 / dt, xl, xu, lower, upper)
    if bad >= 0:
        return BUILD_INFEASIBLE, math.nan
    damping = rec["damping"]
    w2 = rec["w2"]
    neg_gain = rec["neg_gain"]
    b = rec["target"]
    for k in range(6):
        b[k] = (neg_gain[k] * F[k]) * sigma
    for i in range(nv):
        s = 0.0
        for k in range(6):
            s += (w2[k] * J[k, i]) * b[k]
        f[i] = s
        for j in range(i, nv):
            s = 0.0
            for k in range(6):
                s += J[k, i] * (w2[k] * J[k, j])
            H[i, j] = s
            H[j, i] = s
        H[i, i] += damping
    if not (_all_finite(f) and _all_finite(H)):
        return QP_NOT_FINITE, math.nan
    if not solve:
        return BUILD_OK, math.nan
    code, fval = box_qp_kernel(H, f, lower, upper, x, warm)
    if A_rows is None or code != 0:
        return code, fval
    return rows_after_box_kernel(H, f, lower, upper, A_rows, b_rows, x, warm[0])
