"""Compiled admittance QP: the build kernel against NumPy, the boxqp solver against brute force and KKT."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.admittance._qp import QP_NOT_CONVEX, box_qp_kernel
from forcectl.admittance.backends import available_backends, make_backend
from forcectl.config import AdmittanceParams
from forcectl.errors import ConfigError, InputError, SolverError

DT = 0.002


def brute_force(H, f, lo, hi):
    """Exact box-QP minimiser by enumerating every active set (n <= 7)."""
    n = f.size
    best, best_val = None, np.inf
    for states in itertools.product((0, 1, 2), repeat=n):
        s = np.array(states)
        if np.any((s == 1) & ~np.isfinite(lo)) or np.any((s == 2) & ~np.isfinite(hi)):
            continue
        x = np.where(s == 1, lo, np.where(s == 2, hi, 0.0))
        free = s == 0
        if free.any():
            x[free] = np.linalg.solve(H[np.ix_(free, free)], -(f[free] + H[np.ix_(free, ~free)] @ x[~free]))
        if np.any(x < lo - 1e-12) or np.any(x > hi + 1e-12):
            continue
        val = 0.5 * x @ H @ x + f @ x
        if val < best_val:
            best, best_val = x, val
    return best


def kkt_residual(H, f, lo, hi, x):
    g = H @ x + f
    r = np.where(x <= lo, np.minimum(g, 0.0), np.where(x >= hi, np.maximum(g, 0.0), g))
    r[lo == hi] = 0.0  # fixed variables
    return float(np.abs(r).max())


def random_problem(rng, n):
    A = rng.normal(size=(n + 2, n))
    H = A.T @ A + 1e-3 * np.eye(n)
    f = rng.normal(size=n) * 3
    lo = -rng.uniform(0.05, 1.0, n)
    hi = rng.uniform(0.05, 1.0, n)
    shift = rng.normal(size=n) * 0.5 * rng.integers(0, 2, n)  # some boxes exclude 0
    lo, hi = lo + shift, hi + shift
    lo[rng.random(n) < 0.15] = -np.inf
    hi[rng.random(n) < 0.15] = np.inf
    k = rng.random(n) < 0.1
    hi[k] = lo[k] = np.where(np.isfinite(lo[k]), lo[k], 0.0)  # fixed variables
    return H, f, lo, hi


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_box_qp_matches_brute_force_and_kkt(n):
    rng = np.random.default_rng(n)
    state = np.zeros((2, n))
    for _ in range(150 if n < 7 else 25):  # 3^7 active sets per brute force
        H, f, lo, hi = random_problem(rng, n)
        x = np.empty(n)
        code, fval = box_qp_kernel(H, f, lo, hi, x, state)  # warm-started from the previous problem
        assert code == 0
        np.testing.assert_allclose(x, brute_force(H, f, lo, hi), atol=1e-9, rtol=0)
        assert np.all(x >= lo) and np.all(x <= hi)
        assert kkt_residual(H, f, lo, hi, x) <= 1e-12 * (1 + np.abs(f).max())
        assert fval == pytest.approx(0.5 * x @ H @ x + f @ x, abs=1e-12)
        # cold start gives the same point
        x2 = np.empty(n)
        assert box_qp_kernel(H, f, lo, hi, x2, np.zeros((2, n)))[0] == 0
        np.testing.assert_allclose(x2, x, atol=1e-12, rtol=0)


def test_box_qp_degenerate_vertex():
    """Unconstrained optimum exactly on a corner (zero multipliers): solved, no cycling."""
    H = np.array([[2.0, 1.0], [1.0, 2.0]])
    x_star = np.array([0.5, -0.25])
    f = -H @ x_star
    for state in (np.zeros((2, 2)), np.array([[1.0, -1.0], [0.5, -0.25]]), np.array([[-1.0, 1.0], [0.0, 0.0]])):
        x = np.empty(2)
        code, _ = box_qp_kernel(H, f, np.array([-1.0, -0.25]), np.array([0.5, 1.0]), x, state)
        assert code == 0
        np.testing.assert_allclose(x, x_star, atol=1e-15)


def test_box_qp_not_convex_is_reported_and_clears_warm_start():
    H = np.array([[1.0, 0.0], [0.0, -1.0]])
    state = np.ones((2, 2))
    x = np.empty(2)
    code, fval = box_qp_kernel(H, np.array([0.1, 0.1]), np.full(2, -1.0), np.full(2, 1.0), x, np.zeros((2, 2)))
    assert code == QP_NOT_CONVEX and np.isnan(fval)
    backend = make_backend("boxqp", 2)
    backend.state[:] = state
    got, status, _ = backend.solve(H, np.array([0.1, 0.1]), np.full(2, -np.inf), np.full(2, np.inf))
    assert got is None and "positive definite" in status
    np.testing.assert_array_equal(backend.state, 0.0)


def test_boxqp_backend_registered_and_takes_no_options():
    assert "boxqp" in available_backends()
    with pytest.raises(ConfigError, match="boxqp"):
        make_backend("boxqp", 3, {"eps": 1.0})


def _numpy_qp(model, params, q, F, sigma, dt, lo_x=None, hi_x=None):
    """The admittance QP written out with NumPy (the reference for the build kernel)."""
    J = model.jacobian(q)
    W2 = np.diag(params.weight_diagonal**2)
    G = params.gain_matrix_diagonal
    H = J.T @ W2 @ J + params.damping * np.eye(model.nv)
    f = -J.T @ W2 @ (sigma * G * F)
    v = model.velocity_limits
    upper = np.minimum(v, np.maximum((model.q_upper - q) / dt, 0.0))
    lower = np.maximum(-v, np.minimum((model.q_lower - q) / dt, 0.0))
    if lo_x is not None:
        lower = np.maximum(lower, lo_x)
    if hi_x is not None:
        upper = np.minimum(upper, hi_x)
    return H, f, lower, upper


@pytest.mark.parametrize("robot", ["rems", "panda"])
@pytest.mark.parametrize("weighted", [False, True])
def test_build_kernel_matches_numpy(robot, weighted):
    model = RobotModel.rems() if robot == "rems" else RobotModel.from_example_robot_data(robot)
    params = AdmittanceParams(weights=(3.0, 1.0, 2.0, 0.5, 0.5, 4.0)) if weighted else AdmittanceParams()
    solver = AdmittanceSolver(model, params)
    rng = np.random.default_rng(5)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    for k in range(50):
        q = rng.uniform(lo - 0.01, hi + 0.01)  # some joints beyond their limits
        F = rng.normal(size=6) * 10
        extra = {}
        if k % 2:
            c = rng.normal(size=model.nv) * 0.01
            extra = {"dq_lower": c - 0.05, "dq_upper": c + 0.05}
        H, f, lower, upper = solver.qp(q, F, 1.3, DT, **extra)
        Hr, fr, lr, ur = _numpy_qp(model, params, q, F, 1.3, DT, extra.get("dq_lower"), extra.get("dq_upper"))
        np.testing.assert_allclose(H, Hr, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(f, fr, rtol=1e-12, atol=1e-16)
        np.testing.assert_array_equal(lower, lr)
        np.testing.assert_array_equal(upper, ur)
        dq = solver.solve(q, F, 1.3, DT, **extra)
        assert kkt_residual(H, f, lower, upper, dq) <= 1e-13
        if robot == "rems":  # the brute force of 3^7 active sets is slow for the Panda
            np.testing.assert_allclose(dq, brute_force(Hr, fr, lr, ur), atol=1e-12, rtol=0)


def test_fused_default_equals_daqp_on_a_sequence():
    model = RobotModel.rems()
    fused = AdmittanceSolver(model)
    daqp = AdmittanceSolver(model, backend="daqp")
    rng = np.random.default_rng(9)
    q = np.array(model.q_neutral)
    for _ in range(300):
        F = rng.normal(size=6) * np.array([8, 8, 8, 0.2, 0.2, 0.2])
        a = fused.solve_result(q, F, 1.7, DT)
        b = daqp.solve_result(q, F, 1.7, DT)
        np.testing.assert_allclose(a.dq, b.dq, atol=1e-12, rtol=0)
        assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-15)
        q = q + a.dq * DT


def test_fast_path_validation_names_the_signal():
    model = RobotModel.rems()
    solver = AdmittanceSolver(model)
    q = np.array(model.q_neutral)
    F = np.zeros(6)
    bad_q = q.copy()
    bad_q[1] = np.inf
    with pytest.raises(InputError, match="q"):
        solver.solve(bad_q, F, 1.0, DT)
    with pytest.raises(InputError, match="F_H"):
        solver.solve(q, np.array([0, 0, np.nan, 0, 0, 0.0]), 1.0, DT)
    with pytest.raises(InputError, match="dq_lower"):
        solver.solve(q, F, 1.0, DT, dq_lower=np.array([0, np.inf, 0, 0, 0.0]))
    with pytest.raises(InputError, match="dq_upper"):
        solver.solve(q, F, 1.0, DT, dq_upper=np.array([0, 0, np.nan, 0, 0.0]))
    J = model.jacobian(q)
    J[2, 2] = np.nan
    with pytest.raises(InputError, match="J"):
        solver.solve(q, F, 1.0, DT, J=J)
    with pytest.raises(ConfigError, match="sigma"):
        solver.solve(q, F, -1.0, DT)
    with pytest.raises(ConfigError, match="dt"):
        solver.solve(q, F, 1.0, 0.0)
    with pytest.raises(SolverError, match="infeasible"):
        solver.solve(q, F, 1.0, DT, dq_lower=np.full(5, 1.0))
    # the list forms take the validated path and give the same answer
    F2 = np.array([3.0, -1.0, 0.5, 0.0, 0.1, 0.0])
    np.testing.assert_array_equal(solver.solve(list(q), list(F2), 1, DT), solver.solve(q, F2, 1.0, DT))


_SCRIPT = """
import json, numpy as np
from forcectl.admittance import AdmittanceSolver, RobotModel
m = RobotModel.from_example_robot_data("ur5")
s = AdmittanceSolver(m)
rng = np.random.default_rng(4)
out = []
for _ in range(5):
    F = rng.normal(size=6) * 20
    out.append(s.solve(np.array(m.q_neutral), F, 1.7, 0.002, dq_lower=np.full(6, -0.05)).tolist())
print(json.dumps(out))
"""


def test_interpreted_kernels_give_the_same_dq():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    run = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, check=True)
    interpreted = np.array(json.loads(run.stdout))
    compiled_run = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, check=True)
    np.testing.assert_allclose(interpreted, np.array(json.loads(compiled_run.stdout)), atol=1e-15, rtol=0)


def test_solve_of_the_kernel_shapes_equals_solve_of_converted_inputs_and_still_checks_values():
    model = RobotModel.rems()
    fast = AdmittanceSolver(model)
    ref = AdmittanceSolver(model)
    rng = np.random.default_rng(12)
    q = np.array(model.q_neutral)
    for k in range(100):
        F = rng.normal(size=6) * 10
        J = model.jacobian(q)
        lo = hi = None
        if k % 2:
            lo, hi = np.full(5, -0.01), np.full(5, 0.012)
        a = fast.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J)
        as_list = None if lo is None else lo.tolist()
        b = ref.solve(
            q.tolist(), F.tolist(), 1.7, DT, dq_lower=as_list, dq_upper=None if hi is None else hi, J=J.tolist()
        )
        np.testing.assert_array_equal(a, b)
        q = q + a * DT
    bad = np.array([0.0, np.nan, 0, 0, 0, 0])
    with pytest.raises(InputError, match="F_H"):
        fast.solve(q, bad, 1.0, DT, J=model.jacobian(q))
    with pytest.raises(SolverError, match="infeasible"):
        fast.solve(q, np.zeros(6), 1.0, DT, dq_lower=np.full(5, 1.0), J=model.jacobian(q))
    daqp = AdmittanceSolver(model, backend="daqp")  # other backends: the same call through solve()
    np.testing.assert_allclose(
        daqp.solve(q, np.ones(6), 1.0, DT, J=model.jacobian(q)),
        fast.solve(q, np.ones(6), 1.0, DT),
        atol=1e-12,
    )


@pytest.mark.parametrize(
    "sigma, dt", [(math.nan, DT), (math.inf, DT), (-1.0, DT), (1.0, 0.0), (1.0, math.nan), (1.0, -DT)]
)
def test_solve_refuses_bad_sigma_and_dt_with_or_without_J(sigma, dt):
    model = RobotModel.rems()
    s = AdmittanceSolver(model)
    q = np.array(model.q_neutral)
    J = model.jacobian(q)
    with pytest.raises(ConfigError) as fast:
        s.solve(q, np.ones(6), sigma, dt, J=J)
    with pytest.raises(ConfigError) as ref:
        s.solve(q, np.ones(6), sigma, dt)
    assert str(fast.value) == str(ref.value) and ("sigma" in str(ref.value) or "dt" in str(ref.value))


@pytest.mark.parametrize("backend", ["boxqp", "daqp"])
def test_solver_survives_pickle_and_deepcopy(backend):
    import copy
    import pickle

    model = RobotModel.rems()
    s = AdmittanceSolver(model, backend=backend)
    q = np.array(model.q_neutral)
    F = np.array([2.0, -1.0, 0.5, 0.0, 0.0, 0.0])
    s.solve(q, F, 1.7, DT)
    try:
        copies = [pickle.loads(pickle.dumps(s)), copy.deepcopy(s)]
    except (TypeError, pickle.PicklingError):
        pytest.skip(f"the {backend} backend's workspace cannot be copied")
    F2 = np.array([-1.0, 3.0, 0.0, 0.0, 0.1, 0.0])
    ref_dq = s.solve(q, F2, 0.7, DT)
    ref_qp = s.qp(q, F2, 0.7, DT)
    for c in copies:
        np.testing.assert_allclose(c.solve(q, F2, 0.7, DT), ref_dq, atol=1e-12)
        for a, b in zip(c.qp(q, F2, 0.7, DT), ref_qp, strict=True):  # the views follow the copy's workspace
            np.testing.assert_array_equal(a, b)
        assert c.solve_result(q, F2, 0.7, DT).objective == pytest.approx(s.objective(q, F2, 0.7, ref_dq), abs=1e-15)


def test_jacobian_of_a_non_finite_q_raises_naming_q_not_garbage():
    model = RobotModel.rems()
    q = np.array(model.q_neutral)
    q[1] = math.nan
    with pytest.raises(InputError) as e:
        model.jacobian(q)
    assert e.value.signal == "q"
    with pytest.raises(InputError):
        model.tip_and_jacobian(q)


@pytest.mark.parametrize("backend", ["boxqp", "daqp", "osqp"])
def test_overflowing_qp_is_a_solver_error_on_every_backend(backend):
    model = RobotModel.rems()
    s = AdmittanceSolver(model, backend=backend)
    q = np.array(model.q_neutral)
    with pytest.raises(SolverError):
        s.solve(q, np.array([1e300, 0, 0, 0, 0, 0.0]), 1e300, DT)  # sigma G F_H overflows to inf
    np.testing.assert_allclose(
        s.solve(q, np.array([1.0, 0, 0, 0, 0, 0]), 1.0, DT), s.solve(q, np.array([1.0, 0, 0, 0, 0, 0]), 1.0, DT)
    )
