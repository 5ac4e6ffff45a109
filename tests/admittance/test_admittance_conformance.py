"""Conformance suite: every installed QP backend solves the same named problems to the same dq.

One test per (backend, problem), generated from ``available_backends()``: the
persistent ``daqp`` and ``osqp`` workspaces and ``qpsolvers/<name>`` for every
solver qpsolvers finds installed. The reference is an independent brute-force
solution of the box QP (enumerating every active set and keeping the one that
satisfies the KKT conditions), so a backend cannot agree with itself by accident.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest
from admittance_problems import PROBLEMS, Problem, model

from forcectl.admittance import AdmittanceSolver
from forcectl.admittance.backends import available_backends

BACKENDS = available_backends()
TOL = 1e-6  # agreement required between backends [m/s or rad/s]


def brute_force_box_qp(H, f, lo, hi):
    """Exact minimiser of 0.5 x'Hx + f'x on lo <= x <= hi by active-set enumeration (n <= 7)."""
    n = f.size
    best, best_val = None, np.inf
    for states in itertools.product((0, 1, 2), repeat=n):  # 0 free, 1 at lower, 2 at upper
        s = np.array(states)
        x = np.where(s == 1, lo, np.where(s == 2, hi, 0.0))
        free = s == 0
        if free.any():
            A = H[np.ix_(free, free)]
            b = -(f[free] + H[np.ix_(free, ~free)] @ x[~free])
            x[free] = np.linalg.solve(A, b)
        if np.any(x < lo - 1e-12) or np.any(x > hi + 1e-12):
            continue
        val = 0.5 * x @ H @ x + f @ x
        if val < best_val:
            best, best_val = x, val
    return best


@cache
def reference(problem: Problem) -> np.ndarray:
    solver = AdmittanceSolver(model(problem.robot))
    q, F, sigma, dt, extra = problem.args()
    H, f, lo, hi = solver.qp(q, F, sigma, dt, **extra)
    return brute_force_box_qp(H, f, lo, hi)


def test_default_and_osqp_are_available():
    assert BACKENDS[:2] == ("daqp", "osqp")


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_agrees_on_named_problem(backend, problem):
    solver = AdmittanceSolver(model(problem.robot), backend=backend)
    q, F, sigma, dt, extra = problem.args()
    r = solver.solve_result(q, F, sigma, dt, **extra)
    assert r.backend == backend and r.status == "solved"
    assert r.satisfies_bounds(0.0)
    np.testing.assert_allclose(r.dq, reference(problem), atol=TOL, rtol=0)
    # solving the same tick again (warm-started) gives the same answer
    np.testing.assert_allclose(solver.solve(q, F, sigma, dt, **extra), r.dq, atol=TOL, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_tracks_a_sequence(backend):
    """A 200-tick sequence with changing q and F_H: each tick agrees with the default backend."""
    m = model("rems")
    rng = np.random.default_rng(2026)
    ref = AdmittanceSolver(m)
    other = AdmittanceSolver(m, backend=backend)
    q = np.array(m.q_neutral)
    dt = 0.002
    F = np.zeros(6)
    for _ in range(200):
        F = 0.9 * F + rng.normal(size=6) * np.array([5, 5, 5, 0.2, 0.2, 0.2])
        a = ref.solve(q, F, 1.7, dt)
        b = other.solve(q, F, 1.7, dt)
        np.testing.assert_allclose(b, a, atol=TOL, rtol=0)
        q = m.integrate(q, a, dt)
