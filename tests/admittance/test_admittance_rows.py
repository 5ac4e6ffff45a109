"""Box + general rows (virtual fixtures) in the admittance QP: exact on every backend, defined when infeasible.

References are independent of forcectl's kernels: a brute-force enumeration of
every active set (box states x row subsets, KKT solved with NumPy, multipliers
checked), non-negative least squares for the KKT multipliers of a given point,
and scipy's HiGHS linear program for the smallest possible row violation.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest
from admittance_problems import ROW_PROBLEMS, RowProblem, model
from scipy.optimize import linprog, nnls

from forcectl.admittance import AdmittanceSolver
from forcectl.admittance._rows import (
    ROWS_INFEASIBLE,
    ROWS_OK,
    least_violation_kernel,
    relaxed_rhs,
    rows_qp_kernel,
)
from forcectl.admittance.backends import available_backends
from forcectl.errors import InputError

BACKENDS = available_backends()
TOL = 1e-8  # agreement between backends and the reference [m/s or rad/s]


def brute_force_rows(H, f, lo, hi, A, b):
    """Exact minimiser by enumerating box states (free, lower, upper) and active row subsets; None if infeasible."""
    n, m = f.size, b.size
    best, best_val = None, np.inf
    for states in itertools.product((0, 1, 2), repeat=n):
        s = np.array(states)
        if np.any((s == 1) & ~np.isfinite(lo)) or np.any((s == 2) & ~np.isfinite(hi)):
            continue
        fixed = s != 0
        for k in range(m + 1):
            for act in itertools.combinations(range(m), k):
                E = np.vstack([np.eye(n)[fixed], A[list(act)]]) if (fixed.any() or k) else np.zeros((0, n))
                e = np.concatenate([np.where(s == 1, lo, hi)[fixed], b[list(act)]])
                K = np.block([[H, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
                try:
                    sol = np.linalg.solve(K, np.concatenate([-f, e]))
                except np.linalg.LinAlgError:
                    continue
                x = sol[:n]
                if np.any(x < lo - 1e-10) or np.any(x > hi + 1e-10) or np.any(A @ x < b - 1e-10):
                    continue
                val = 0.5 * x @ H @ x + f @ x
                if val < best_val - 1e-15:
                    best, best_val = x, val
    return best


def kkt_residual(H, f, lo, hi, A, b, x, act_tol=1e-9):
    """Stationarity residual with NNLS multipliers on the active constraints, plus the primal violation."""
    n = f.size
    C, d = [], []
    for j in range(n):
        if np.isfinite(lo[j]):
            C.append(np.eye(n)[j])
            d.append(lo[j])
        if np.isfinite(hi[j]):
            C.append(-np.eye(n)[j])
            d.append(-hi[j])
    C.extend(A)
    d.extend(b)
    C, d = np.array(C), np.array(d)
    active = C @ x - d <= act_tol * (1 + np.abs(d))
    g = H @ x + f
    if active.any():
        lam, res = nnls(C[active].T, g)
    else:
        res = float(np.linalg.norm(g))
    primal = float(np.max(np.maximum(d - C @ x, 0.0)))
    return max(res, primal)


@cache
def reference(problem: RowProblem):
    solver = AdmittanceSolver(model(problem.base.robot))
    q, F, sigma, dt, extra = problem.args()
    A, b = extra.pop("A_ineq"), extra.pop("b_ineq")
    H, f, lo, hi = solver.qp(q, F, sigma, dt, **extra)
    return H, f, lo, hi, A, b


def random_problem(rng, n, m):
    Q = rng.normal(size=(n + 1, n))
    H = Q.T @ Q + 1e-3 * np.eye(n)
    f = rng.normal(size=n)
    lo, hi = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
    lo[rng.random(n) < 0.15] = -np.inf
    hi[rng.random(n) < 0.15] = np.inf
    A = rng.normal(size=(m, n))
    b = rng.normal(size=m) * 0.5
    return H, f, lo, hi, A, b


@pytest.mark.parametrize("m", [1, 2, 3])
def test_rows_kernel_matches_brute_force_and_kkt(m):
    rng = np.random.default_rng(100 + m)
    n_infeasible = 0
    for _ in range(40):
        H, f, lo, hi, A, b = random_problem(rng, 5, m)
        x = np.empty(5)
        code, fval = rows_qp_kernel(H, f, lo, hi, A, b, x)
        ref = brute_force_rows(H, f, lo, hi, A, b)
        if ref is None:
            assert code == ROWS_INFEASIBLE
            n_infeasible += 1
            continue
        assert code == ROWS_OK
        np.testing.assert_allclose(x, ref, atol=1e-9, rtol=0)
        assert kkt_residual(H, f, lo, hi, A, b, x) <= 1e-9
        assert np.all(x >= lo) and np.all(x <= hi)  # the box exactly
        assert fval == pytest.approx(0.5 * x @ H @ x + f @ x, abs=1e-12)
    if m == 3:
        assert n_infeasible > 0  # the random set does exercise infeasibility


def test_rows_kernel_degenerate_duplicate_and_equal_bounds():
    H = np.diag([1.0, 2.0, 3.0])
    f = np.array([1.0, 1.0, 1.0])
    lo = np.array([-1.0, 0.2, -1.0])
    hi = np.array([1.0, 0.2, 1.0])  # x1 fixed
    A = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])  # the same row three times
    b = np.array([0.5, 0.5, 1.0])
    x = np.empty(3)
    code, _ = rows_qp_kernel(H, f, lo, hi, A, b, x)
    assert code == ROWS_OK
    np.testing.assert_allclose(x, [0.5, 0.2, -1.0 / 3.0], atol=1e-12)


def test_rows_with_minus_infinity_never_bind():
    H, f, lo, hi, A, b = random_problem(np.random.default_rng(7), 5, 3)
    b[:] = -np.inf
    x, x0 = np.empty(5), np.empty(5)
    rows_qp_kernel(H, f, lo, hi, A, b, x)
    rows_qp_kernel(H, f, lo, hi, A[:0], b[:0], x0)
    np.testing.assert_allclose(x, x0, atol=1e-14)


def test_least_violation_equals_linear_program():
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(60):
        H, f, lo, hi, A, b = random_problem(rng, 5, 3)
        lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
        b = b + 2.0  # mostly infeasible in the box
        w = np.ones(3)
        x = np.empty(5)
        code, t = least_violation_kernel(lo, hi, A, b, w, x)
        assert code == ROWS_OK
        # LP: min t s.t. A x + t >= b, lo <= x <= hi, t >= 0
        lp = linprog(
            np.r_[np.zeros(5), 1.0],
            A_ub=-np.c_[A, w],
            b_ub=-b,
            bounds=[*zip(lo, hi, strict=True), (0, None)],
            method="highs",
        )
        assert lp.status == 0
        assert t == pytest.approx(lp.fun, abs=1e-6)
        assert t >= lp.fun - 1e-9  # never below the true minimum: the relaxed rows stay feasible
        assert np.all(A @ x >= b - t * w - 1e-9) and np.all(x >= lo) and np.all(x <= hi)
        checked += lp.fun > 1e-6
    assert checked > 10


def test_relaxation_is_none_when_feasible():
    H, f, lo, hi, A, b = random_problem(np.random.default_rng(3), 5, 2)
    lo, hi = np.full(5, -1.0), np.full(5, 1.0)
    assert relaxed_rhs(lo, hi, A, np.full(2, -10.0)) is None


# -- every backend on the named fixture problems ------------------------------------------------


@pytest.mark.parametrize("problem", ROW_PROBLEMS, ids=lambda p: p.name)
@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_agrees_on_named_row_problem(backend, problem):
    solver = AdmittanceSolver(model(problem.base.robot), backend=backend)
    q, F, sigma, dt, extra = problem.args()
    r = solver.solve_result(q, F, sigma, dt, **extra)
    assert r.status == problem.expect
    assert r.satisfies_bounds(0.0)  # the box exactly, on every backend, relaxed or not
    H, f, lo, hi, A, b = reference(problem)
    assert r.b_ineq is not None
    ref = brute_force_rows(H, f, lo, hi, A, np.array(r.b_ineq)) if problem.base.robot == "rems" else None
    if problem.expect == "solved":
        np.testing.assert_array_equal(r.b_ineq, b)
    if ref is not None:
        np.testing.assert_allclose(r.dq, ref, atol=TOL, rtol=0)
    assert kkt_residual(H, f, lo, hi, A, r.b_ineq, r.dq) <= (1e-9 if problem.base.robot == "rems" else 1e-7)
    # exact active-set backends to rounding; first-order ones (OSQP at 1e-10) where their polish cannot apply
    assert r.row_violation() <= (1e-12 if backend in ("boxqp", "daqp") else 1e-9)
    # warm-started again: the same answer
    np.testing.assert_allclose(solver.solve(q, F, sigma, dt, **extra), r.dq, atol=TOL, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backends_agree_with_the_default_on_row_problems(backend):
    for problem in ROW_PROBLEMS:
        q, F, sigma, dt, extra = problem.args()
        a = AdmittanceSolver(model(problem.base.robot)).solve(q, F, sigma, dt, **extra)
        b = AdmittanceSolver(model(problem.base.robot), backend=backend).solve(q, F, sigma, dt, **extra)
        np.testing.assert_allclose(b, a, atol=1e-7 if problem.base.robot == "panda" else TOL, rtol=0)


def _problem(name):
    return next(p for p in ROW_PROBLEMS if p.name == name)


def test_inside_the_safety_distance_never_goes_deeper():
    """Retreat faster than the box allows: the tip retreats as fast as it can, never approaches."""
    p = _problem("inside_retreat_too_fast")
    q, F, sigma, dt, extra = p.args()
    r = AdmittanceSolver(model("rems")).solve_result(q, F, sigma, dt, **extra)
    assert r.status == "relaxed: retreat" and 0.0 < r.relaxation <= 1.0
    v_n = float(extra["A_ineq"][0] @ r.dq)
    assert v_n >= 0.0
    assert v_n == pytest.approx(model("rems").velocity_limits[2], rel=1e-6)  # the stage limit: fastest retreat


def test_two_opposite_penetrations_hold_still_along_them():
    p = _problem("two_inside_conflicting")
    q, F, sigma, dt, extra = p.args()
    r = AdmittanceSolver(model("rems")).solve_result(q, F, sigma, dt, **extra)
    assert r.relaxation == pytest.approx(1.0)
    np.testing.assert_allclose(extra["A_ineq"] @ r.dq, 0.0, atol=1e-12)  # neither is approached


def test_window_that_forces_approach_gives_the_least_violation():
    p = _problem("window_forces_approach")
    q, F, sigma, dt, extra = p.args()
    r = AdmittanceSolver(model("rems")).solve_result(q, F, sigma, dt, **extra)
    assert r.status == "relaxed: approach"
    # the slowest approach the window allows: -4 mm/s against the permitted -1 mm/s
    assert float(extra["A_ineq"][0] @ r.dq) == pytest.approx(-0.004, abs=1e-9)
    assert r.relaxation == pytest.approx(0.003, abs=1e-8)


def test_no_rows_is_the_box_solve():
    m = model("rems")
    q, F = np.zeros(5), np.array([1.0, 2.0, -3.0, 0.0, 0.1, 0.0])
    s = AdmittanceSolver(m)
    a = s.solve(q, F, 1.0, 0.002)
    b = s.solve(q, F, 1.0, 0.002, A_ineq=np.zeros((0, 5)), b_ineq=np.zeros(0))
    np.testing.assert_array_equal(a, b)
    assert s.solve_result(q, F, 1.0, 0.002).A_ineq is None


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"A_ineq": np.zeros((1, 5))}, "b_ineq"),
        ({"b_ineq": np.zeros(1)}, "A_ineq"),
        ({"A_ineq": np.zeros((1, 4)), "b_ineq": np.zeros(1)}, "A_ineq"),
        ({"A_ineq": np.full((1, 5), np.nan), "b_ineq": np.zeros(1)}, "A_ineq"),
        ({"A_ineq": np.ones((1, 5)), "b_ineq": np.array([np.nan])}, "b_ineq"),
        ({"A_ineq": np.ones((1, 5)), "b_ineq": np.array([np.inf])}, "b_ineq"),
        ({"A_ineq": np.ones((1, 5)), "b_ineq": np.zeros((1, 1))}, "b_ineq"),
    ],
)
def test_bad_rows_name_the_signal(kwargs, name):
    s = AdmittanceSolver(model("rems"))
    with pytest.raises(InputError) as e:
        s.solve(np.zeros(5), np.zeros(6), 1.0, 0.002, **kwargs)
    assert e.value.signal == name


def test_solve_with_rows_and_J_given_equals_solve():
    p = _problem("three_fixtures")
    q, F, sigma, dt, extra = p.args()
    s = AdmittanceSolver(model("rems"))
    J = model("rems").jacobian(q)
    rows = {k: np.asarray(v, dtype=np.float64) for k, v in extra.items()}
    a = s.solve(q, F, float(sigma), dt, J=J, **rows)
    np.testing.assert_array_equal(a, s.solve(q, F, sigma, dt, **extra))
