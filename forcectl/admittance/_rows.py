"""Compiled exact solver for the admittance QP with the joint box and a few general inequality rows.

The problem (H symmetric positive definite, ``A`` (m, n), m small)::

    minimise  0.5 x'Hx + f'x    subject to   lo <= x <= hi,   A x >= b

is solved by the dual active-set method of Goldfarb and Idnani (1983): start
from the unconstrained minimiser ``-H^-1 f`` (dual feasible, every multiplier
zero), add the most violated constraint, and move primal and dual together
(dropping any active constraint whose multiplier reaches zero on the way)
until that constraint holds with equality; stop when none is violated. Each
step solves the KKT system of the working set from scratch (a dense system of
size n + |working set|, at most 2n for these problems, Gaussian elimination with
partial pivoting), which keeps the method short and exact to rounding at the
sizes of an admittance tick. The method needs no feasible start and detects
infeasibility exactly: a violated constraint that depends linearly on the
working set with no multiplier able to decrease has no feasible point.

Constraints are ordered: ``x_j >= lo_j`` (j < n), ``-x_j >= -hi_j`` (n <= j < 2n),
then the rows of ``A``; infinite bounds and rows with ``b = -inf`` never bind.

Infeasibility (the rows cannot all hold inside the box) has one defined answer,
:func:`least_violation_kernel`: the smallest common relaxation ``t >= 0`` of the
rows along a direction ``w >= 0`` (``A x >= b - t w``) that makes the problem
feasible, from the phase-1 QP ``min 0.5 (t^2 + eps |x|^2)`` over the box and the
relaxed rows, solved by the same method. The admittance solver
(:mod:`forcectl.admittance.solver`) uses it in two levels, see there.

The solution is clipped into the box (a no-op up to rounding) so the box holds exactly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._jit import njit
from ..errors import InputError

__all__ = [
    "STATUS_RELAXED_APPROACH",
    "STATUS_RELAXED_RETREAT",
    "STATUS_SOLVED",
    "ROWS_INFEASIBLE",
    "ROWS_ITERATION_LIMIT",
    "ROWS_NOT_CONVEX",
    "ROWS_OK",
    "check_rows",
    "least_violation_kernel",
    "relaxed_rhs",
    "rows_after_box_kernel",
    "rows_qp_kernel",
]

STATUS_SOLVED = "solved"
STATUS_RELAXED_RETREAT = "relaxed: retreat"
STATUS_RELAXED_APPROACH = "relaxed: approach"

ROWS_OK = 0
ROWS_NOT_CONVEX = 3  # H is not positive definite (the same code as the box solver's)
ROWS_ITERATION_LIMIT = 4
ROWS_INFEASIBLE = 6  # no x satisfies the box and the rows together

_INF = math.inf
_PHASE1_EPS = 1e-6  # weight of |x - x_prev|^2 in the phase-1 objective (makes it strictly convex)
_PROX_STEPS = 30  # proximal-point steps of phase 1 at most


@njit
def _cholesky_inverse_solve(H: Any, f: Any, x: Any) -> bool:
    """The unconstrained minimiser -H^-1 f into x by Cholesky; False when H is not positive definite."""
    n = f.shape[0]
    L = np.zeros((n, n))
    for a in range(n):
        for c in range(a + 1):
            s = H[a, c]
            for k in range(c):
                s -= L[a, k] * L[c, k]
            if a == c:
                if not s > 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, c] = s / L[c, c]
    for a in range(n):
        s = -f[a]
        for k in range(a):
            s -= L[a, k] * x[k]
        x[a] = s / L[a, a]
    for a in range(n - 1, -1, -1):
        s = x[a]
        for k in range(a + 1, n):
            s -= L[k, a] * x[k]
        x[a] = s / L[a, a]
    return True


@njit
def _lu_solve(K: Any, rhs: Any, size: int) -> bool:
    """Solve K[:size, :size] y = rhs[:size] in place (rhs <- y), partial pivoting; False when singular."""
    scale = 0.0
    for i in range(size):
        for j in range(size):
            v = abs(K[i, j])
            if v > scale:
                scale = v
    tiny = 1e-300 + 1e-15 * scale
    for c in range(size):
        p = c
        best = abs(K[c, c])
        for r in range(c + 1, size):
            v = abs(K[r, c])
            if v > best:
                best = v
                p = r
        if best <= tiny:
            return False
        if p != c:
            for j in range(size):
                tmp = K[c, j]
                K[c, j] = K[p, j]
                K[p, j] = tmp
            tmp = rhs[c]
            rhs[c] = rhs[p]
            rhs[p] = tmp
        for r in range(c + 1, size):
            m = K[r, c] / K[c, c]
            if m != 0.0:
                for j in range(c, size):
                    K[r, j] -= m * K[c, j]
                rhs[r] -= m * rhs[c]
    for r in range(size - 1, -1, -1):
        s = rhs[r]
        for j in range(r + 1, size):
            s -= K[r, j] * rhs[j]
        rhs[r] = s / K[r, r]
    return True


@njit
def _constraints(lo: Any, hi: Any, A: Any, b: Any) -> tuple[Any, Any, Any]:
    """Every constraint as a row ``c_j' x >= d_j`` (C, d) and whether it can bind (finite d)."""
    n = lo.shape[0]
    m = b.shape[0]
    C = np.zeros((2 * n + m, n))
    d = np.empty(2 * n + m)
    live = np.zeros(2 * n + m, dtype=np.bool_)
    for j in range(n):
        C[j, j] = 1.0
        d[j] = lo[j]
        live[j] = lo[j] > -_INF
        C[n + j, j] = -1.0
        d[n + j] = -hi[j]
        live[n + j] = hi[j] < _INF
    for i in range(m):
        for j in range(n):
            C[2 * n + i, j] = A[i, j]
        d[2 * n + i] = b[i]
        live[2 * n + i] = b[i] > -_INF
    return C, d, live


@njit
def _dual_active_set(H: Any, f: Any, C: Any, d: Any, live: Any, x: Any) -> int:
    """Goldfarb-Idnani on ``min 0.5 x'Hx + f'x  s.t.  C x >= d`` (rows where ``live``); x written in place."""
    n = f.shape[0]
    if not _cholesky_inverse_solve(H, f, x):
        return ROWS_NOT_CONVEX
    return _dual_from(H, C, d, live, x, np.empty(n, dtype=np.int64), np.zeros(n), 0)


@njit
def _dual_from(H: Any, C: Any, d: Any, live: Any, x: Any, W: Any, lam: Any, k0: int) -> int:
    """The dual active-set iterations from a dual-feasible start: x optimal on working set ``W[:k0]``.

    ``lam[:k0] >= 0`` are the working set's multipliers (``W``, ``lam`` of size n, written).
    """
    n = x.shape[0]
    nc = d.shape[0]
    in_w = np.zeros(nc, dtype=np.bool_)
    for a in range(k0):
        in_w[W[a]] = True
    k = k0
    size = 2 * n
    K = np.empty((size, size))
    y = np.empty(size)
    cnorm = _row_norms(C)
    htr = 0.0
    for i in range(n):
        htr += abs(H[i, i])
    max_iter = 20 * (n + nc) + 50
    it = 0
    while it < max_iter:
        p = _most_violated(C, d, live, in_w, cnorm, x)
        if p < 0:
            return ROWS_OK
        lam_p = 0.0
        while it < max_iter:
            it += 1
            if not _working_set_step(H, C, W, k, p, K, y):
                return ROWS_NOT_CONVEX
            ct = 0.0
            for i in range(n):
                ct += C[p, i] * y[i]
            t2, drop = _largest_dual_step(lam, y, n, k)
            dependent = ct <= 1e-12 * cnorm[p] * cnorm[p] / (htr + 1e-300)
            if dependent:
                if drop < 0:
                    return ROWS_INFEASIBLE
                t = t2
                full = False
            else:
                s = -d[p]
                for i in range(n):
                    s += C[p, i] * x[i]
                t1 = -s / ct
                if t1 < 0.0:
                    t1 = 0.0
                full = t1 <= t2
                t = t1 if full else t2
                for i in range(n):
                    x[i] += t * y[i]
            for a in range(k):
                lam[a] -= t * y[n + a]
            lam_p += t
            if full:
                if k >= n:  # n independent constraints already active: p cannot be independent of them
                    return ROWS_INFEASIBLE
                W[k] = p
                lam[k] = lam_p
                in_w[p] = True
                k += 1
                break
            # drop the constraint whose multiplier reached zero and retry the same p
            in_w[W[drop]] = False
            for a in range(drop, k - 1):
                W[a] = W[a + 1]
                lam[a] = lam[a + 1]
            k -= 1
    return ROWS_ITERATION_LIMIT


@njit
def _row_norms(C: Any) -> Any:
    """The Euclidean norm of each row of ``C``."""
    nc, n = C.shape
    cnorm = np.empty(nc)
    for j in range(nc):
        s = 0.0
        for i in range(n):
            s += C[j, i] * C[j, i]
        cnorm[j] = math.sqrt(s)
    return cnorm


@njit
def _most_violated(C: Any, d: Any, live: Any, in_w: Any, cnorm: Any, x: Any) -> int:
    """The live row outside the working set most violated at ``x`` (violation over the row's norm), or -1."""
    n = x.shape[0]
    xs = 0.0
    for i in range(n):
        if abs(x[i]) > xs:
            xs = abs(x[i])
    p = -1
    worst = 0.0
    for j in range(d.shape[0]):
        if not live[j] or in_w[j] or cnorm[j] == 0.0:
            continue
        s = -d[j]
        for i in range(n):
            s += C[j, i] * x[i]
        tol = 1e-13 * (abs(d[j]) + cnorm[j] * xs) + 1e-300
        v = -s / cnorm[j]
        if s < -tol and v > worst:
            worst = v
            p = j
    return p


@njit
def _working_set_step(H: Any, C: Any, W: Any, k: int, p: int, K: Any, y: Any) -> bool:
    """Solve the working set's KKT system ``[H C_W'; C_W 0] [z; r] = [c_p; 0]`` into ``y``; False when singular."""
    n = H.shape[0]
    for i in range(n):
        for j in range(n):
            K[i, j] = H[i, j]
        for a in range(k):
            K[i, n + a] = C[W[a], i]
            K[n + a, i] = C[W[a], i]
        y[i] = C[p, i]
    for a in range(k):
        for c in range(k):
            K[n + a, n + c] = 0.0
        y[n + a] = 0.0
    return _lu_solve(K, y, n + k)


@njit
def _largest_dual_step(lam: Any, y: Any, n: int, k: int) -> tuple[float, int]:
    """``(t2, drop)``: the longest step before a working-set multiplier reaches zero, and that row (-1: none)."""
    t2 = _INF
    drop = -1
    for a in range(k):
        r = y[n + a]
        if r > 0.0 and lam[a] / r < t2:
            t2 = lam[a] / r
            drop = a
    return t2, drop


@njit
def _clip_fval(H: Any, f: Any, lo: Any, hi: Any, x: Any) -> float:
    n = f.shape[0]
    for i in range(n):
        if x[i] < lo[i]:
            x[i] = lo[i]
        if x[i] > hi[i]:
            x[i] = hi[i]
    fval = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += H[i, j] * x[j]
        fval += x[i] * (0.5 * s + f[i])
    return fval


@njit
def rows_qp_kernel(H: Any, f: Any, lo: Any, hi: Any, A: Any, b: Any, x: Any) -> tuple[int, float]:
    """Exact minimiser of ``0.5 x'Hx + f'x`` on ``lo <= x <= hi``, ``A x >= b`` into ``x``.

    Returns ``(code, fval)``: :data:`ROWS_OK` and ``fval = 0.5 x'Hx + f'x``, or
    :data:`ROWS_INFEASIBLE`, :data:`ROWS_NOT_CONVEX`, :data:`ROWS_ITERATION_LIMIT`
    with fval = nan (x is then meaningless). On success x is clipped into the
    box (exact bounds); the rows hold to rounding.
    """
    C, d, live = _constraints(lo, hi, A, b)
    code = _dual_active_set(H, f, C, d, live, x)
    if code != ROWS_OK:
        return code, math.nan
    return ROWS_OK, _clip_fval(H, f, lo, hi, x)


@njit
def rows_after_box_kernel(H: Any, f: Any, lo: Any, hi: Any, A: Any, b: Any, x: Any, act: Any) -> tuple[int, float]:
    """:func:`rows_qp_kernel` started from the box QP's solution ``x`` and active set ``act`` (-1, 0, +1 per variable).

    The box optimum with its active bounds as the working set is dual feasible
    (multipliers ``+-(H x + f)_i``, clipped at 0 against rounding), so the dual
    active-set method only adds the violated rows (and drops what they release);
    when no row is violated x is returned as it is. Same result as
    :func:`rows_qp_kernel`, in fewer iterations when the box is active.
    """
    n = f.shape[0]
    m = b.shape[0]
    ok = True
    for i in range(m):
        if b[i] > -_INF:
            s = -b[i]
            sc = abs(b[i])
            for j in range(n):
                s += A[i, j] * x[j]
                sc += abs(A[i, j] * x[j])
            if s < -1e-13 * sc - 1e-300:
                ok = False
                break
    if not ok:
        C, d, live = _constraints(lo, hi, A, b)
        W = np.empty(n, dtype=np.int64)
        lam = np.zeros(n)
        k = 0
        for i in range(n):
            if act[i] != 0.0:
                g = f[i]
                for j in range(n):
                    g += H[i, j] * x[j]
                W[k] = i if act[i] < 0.0 else n + i
                lam[k] = max(g if act[i] < 0.0 else -g, 0.0)
                k += 1
        code = _dual_from(H, C, d, live, x, W, lam, k)
        if code != ROWS_OK:
            return code, math.nan
    return ROWS_OK, _clip_fval(H, f, lo, hi, x)


@njit
def least_violation_kernel(lo: Any, hi: Any, A: Any, b: Any, w: Any, x: Any) -> tuple[int, float]:
    """The smallest ``t >= 0`` with some ``lo <= x <= hi``, ``A x >= b - t w`` (``w >= 0``); x such a point.

    Phase 1 as strictly convex QPs in (x, t): proximal-point steps
    ``min 0.5 (t^2 + eps |x - x_prev|^2)`` (eps = 1e-6, x_prev the previous step's
    x, first 0) over the box, ``t >= 0`` and the relaxed rows, each solved exactly
    by the same dual active-set method, until t stops changing (at most 30
    steps). Every step's t is at least the smallest possible and decreases
    towards it; its x satisfies the relaxed rows, so the rows relaxed by this t
    are feasible. Rows with ``w_i = 0`` stay hard. Returns ``(code, t)``:
    :data:`ROWS_OK`, or :data:`ROWS_INFEASIBLE` (no t helps: a hard row or the
    box excludes every x) with t = nan.
    """
    n = lo.shape[0]
    m = b.shape[0]
    H1 = np.zeros((n + 1, n + 1))
    for i in range(n):
        H1[i, i] = _PHASE1_EPS
    H1[n, n] = 1.0
    f1 = np.zeros(n + 1)
    lo1 = np.empty(n + 1)
    hi1 = np.empty(n + 1)
    lo1[:n] = lo
    hi1[:n] = hi
    lo1[n] = 0.0
    hi1[n] = _INF
    A1 = np.zeros((m, n + 1))
    for i in range(m):
        for j in range(n):
            A1[i, j] = A[i, j]
        A1[i, n] = w[i]
    x1 = np.empty(n + 1)
    C, d, live = _constraints(lo1, hi1, A1, b)
    t_last = _INF
    for _k in range(_PROX_STEPS):  # proximal steps: t converges to the exact minimum (finitely, rows are linear)
        code = _dual_active_set(H1, f1, C, d, live, x1)
        if code != ROWS_OK:
            return code, math.nan
        for i in range(n):
            f1[i] = -_PHASE1_EPS * x1[i]
        if abs(t_last - x1[n]) <= 1e-13 * (1.0 + abs(x1[n])):
            break
        t_last = x1[n]
    for i in range(n):
        xi = x1[i]
        if xi < lo[i]:
            xi = lo[i]
        if xi > hi[i]:
            xi = hi[i]
        x[i] = xi
    return ROWS_OK, max(x1[n], 0.0)


def check_rows(
    A_ineq: ArrayLike | None, b_ineq: ArrayLike | None, nv: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Validated rows ``(A (m, nv), b (m,))`` of ``A dq >= b``, or None without rows (m = 0 included).

    A must be finite; b may hold -inf (a row that cannot bind) but no NaN or +inf.

    Raises:
        InputError: naming ``A_ineq`` or ``b_ineq`` and the offending row.
    """
    if A_ineq is None and b_ineq is None:
        return None
    if A_ineq is None or b_ineq is None:
        missing = "A_ineq" if A_ineq is None else "b_ineq"
        raise InputError(missing, "A_ineq and b_ineq are given together")
    try:
        A = np.asarray(A_ineq, dtype=np.float64)
        b = np.asarray(b_ineq, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError("A_ineq", f"cannot convert to float arrays ({exc})") from None
    if b.ndim != 1:
        raise InputError("b_ineq", "expected shape (m,)", value=b.shape)
    if A.shape != (b.size, nv):
        raise InputError("A_ineq", f"expected shape ({b.size}, {nv})", value=A.shape)
    if b.size == 0:
        return None
    if not np.all(np.isfinite(A)):
        i = int(np.flatnonzero(~np.isfinite(A).all(axis=1))[0])
        raise InputError("A_ineq", "non-finite row", element=i)
    bad = np.isnan(b) | (b == _INF)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError("b_ineq", "NaN or +inf (a row no velocity satisfies)", element=i, value=float(b[i]))
    return np.ascontiguousarray(A), np.ascontiguousarray(b)


def relaxed_rhs(
    lo: NDArray[np.float64], hi: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], str, float] | None:
    """The defined relaxation of rows that cannot hold in the box: ``(b_relaxed, x, status, t)``.

    Level 1, :data:`STATUS_RELAXED_RETREAT`: the rows with ``b_i > 0`` relaxed to
    ``(1 - t) b_i``, t in [0, 1] smallest, the others exact (never deeper). Level 2,
    :data:`STATUS_RELAXED_APPROACH`, only when level 1 cannot help: every finite row
    relaxed by the same smallest ``t`` (``b - t``). ``x`` satisfies the relaxed rows
    in the box (a fallback point). t is enlarged by a relative 1e-9 so the relaxed
    problem stays feasible under rounding. None when the rows are feasible as given.
    """
    x1 = np.empty(lo.size)
    finite = np.isfinite(b)
    w = np.where(finite, np.maximum(b, 0.0), 0.0)
    if w.any():
        code, t = least_violation_kernel(lo, hi, A, b, w, x1)
        if code == ROWS_OK and t <= 1.0:
            if t <= 0.0:
                return None
            t = min(1.0, t * (1.0 + 1e-9) + 1e-12)
            return b - t * w, x1, STATUS_RELAXED_RETREAT, t
    w = np.where(finite, 1.0, 0.0)
    code, t = least_violation_kernel(lo, hi, A, b, w, x1)
    if code != ROWS_OK or t <= 0.0:  # the box is non-empty, so only feasible rows get here
        return None
    t = t * (1.0 + 1e-9) + 1e-12
    return b - t * w, x1, STATUS_RELAXED_APPROACH, t
