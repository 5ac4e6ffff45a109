"""AdmittanceSolver: least squares without bounds, KKT with bounds, invariants, validation."""

from __future__ import annotations

import numpy as np
import pytest
from admittance_problems import DT, PROBLEMS, model
from hypothesis import given, settings
from hypothesis import strategies as st

from forcectl.admittance import AdmittanceSolver, RobotModel, SolveResult
from forcectl.admittance.backends import available_backends
from forcectl.config import AdmittanceParams
from forcectl.errors import ConfigError, InputError, SolverError


def kkt_residual(H, f, lo, hi, x, tol=1e-9):
    """Largest violation of the box-QP optimality conditions at x (0 at the optimum)."""
    g = H @ x + f
    scale = 1.0 + np.abs(x)
    at_hi = x >= hi - tol * scale
    at_lo = x <= lo + tol * scale
    free = ~(at_hi | at_lo)
    primal = max(np.max(lo - x), np.max(x - hi), 0.0)
    stat_free = np.max(np.abs(g[free]), initial=0.0)
    stat_hi = np.max(np.maximum(g[at_hi & ~at_lo], 0.0), initial=0.0)  # g <= 0 at an upper bound
    stat_lo = np.max(np.maximum(-g[at_lo & ~at_hi], 0.0), initial=0.0)  # g >= 0 at a lower bound
    return max(primal, stat_free, stat_hi, stat_lo), at_hi | at_lo


@pytest.fixture(scope="module")
def rems() -> RobotModel:
    return model("rems")


@pytest.mark.parametrize("robot", ["rems", "ur5", "panda"])
def test_unconstrained_equals_lstsq(robot):
    """Bounds far away and damping ~0: dq = lstsq(J, sigma G F_H) (min-norm when redundant)."""
    m = model(robot)
    loose = RobotModel.rems(velocity_limits=[1e3] * 5) if robot == "rems" else m
    params = AdmittanceParams(damping=1e-10)  # ~0 next to the eigenvalues of J^T J (>= 0.05)
    solver = AdmittanceSolver(loose, params)
    rng = np.random.default_rng(42)
    G = params.gain_matrix_diagonal
    for _ in range(5):
        F = rng.normal(size=6) * np.array([1, 1, 1, 0.02, 0.02, 0.02])
        sigma = 0.7
        q = np.array(loose.q_neutral)
        r = solver.solve_result(q, F, sigma, DT)
        if not r.satisfies_bounds():
            pytest.fail("bound violated")
        inside = np.all(r.dq < r.upper - 1e-9) and np.all(r.dq > r.lower + 1e-9)
        assert inside, "test problem meant to be unconstrained"
        J = loose.jacobian(q)
        ref = np.linalg.lstsq(J, sigma * G * F, rcond=None)[0]
        np.testing.assert_allclose(r.dq, ref, atol=1e-8)
        assert r.objective == pytest.approx(np.sum((J @ r.dq - sigma * G * F) ** 2) + 1e-10 * r.dq @ r.dq, abs=1e-12)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
@pytest.mark.parametrize("problem", [p for p in PROBLEMS if p.expect_active], ids=lambda p: p.name)
def test_bounds_active_kkt(problem, backend):
    m = model(problem.robot)
    solver = AdmittanceSolver(m, backend=backend)
    q, F, sigma, dt, extra = problem.args()
    r = solver.solve_result(q, F, sigma, dt, **extra)
    assert r.satisfies_bounds(0.0)
    # q + dq dt within the position limits wherever q started inside them
    q_next = q + r.dq * dt
    inside = (q >= m.q_lower) & (q <= m.q_upper)
    assert np.all(q_next[inside] <= m.q_upper[inside] + 1e-15)
    assert np.all(q_next[inside] >= m.q_lower[inside] - 1e-15)
    H, f, lo, hi = solver.qp(q, F, sigma, dt, **extra)
    res, active = kkt_residual(H, f, lo, hi, r.dq)
    assert active.any(), "problem meant to have an active bound"
    assert res <= 1e-6
    # the objective reported is the admittance objective at dq
    assert r.objective == pytest.approx(solver.objective(q, F, sigma, r.dq), rel=1e-9, abs=1e-15)


def test_zero_wrench_gives_zero_velocity(rems):
    solver = AdmittanceSolver(rems)
    q = np.array([0.01, -0.03, 0.02, 0.2, -0.1])
    solver.solve(q, [100.0, 100, 100, 5, 5, 5], 1.7, DT)  # leave an active set behind
    np.testing.assert_allclose(solver.solve(q, np.zeros(6), 1.7, DT), 0.0, atol=1e-15)
    np.testing.assert_allclose(solver.solve(q, np.ones(6), 0.0, DT), 0.0, atol=1e-15)  # sigma = 0


def test_linear_in_wrench_when_unconstrained(rems):
    solver = AdmittanceSolver(rems)
    F = np.array([0.5, -0.2, 0.3, 0.01, 0.0, 0.0])
    a = solver.solve(rems.q_neutral, F, 1.0, DT)
    b = solver.solve(rems.q_neutral, 2 * F, 1.0, DT)
    c = solver.solve(rems.q_neutral, F, 2.0, DT)
    np.testing.assert_allclose(b, 2 * a, atol=1e-12)
    np.testing.assert_allclose(c, 2 * a, atol=1e-12)


def test_tip_velocity_follows_force_direction(rems):
    """Pure force in free motion: the tip moves along G F (REMS reaches any tip velocity)."""
    solver = AdmittanceSolver(rems)
    F = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 0.0])
    dq = solver.solve(rems.q_neutral, F, 1.0, DT)
    v = rems.jacobian(rems.q_neutral) @ dq
    np.testing.assert_allclose(v[:3], 0.005 * F[:3], rtol=2e-6)  # damping 1e-6 shrinks by ~1e-6


def test_precomputed_jacobian_gives_same_result(rems):
    solver = AdmittanceSolver(rems)
    q = np.array([0.01, 0.02, -0.01, 0.3, -0.2])
    F = np.array([3.0, 1.0, -2.0, 0.1, 0.0, 0.05])
    np.testing.assert_array_equal(solver.solve(q, F, 0.7, DT), solver.solve(q, F, 0.7, DT, J=rems.jacobian(q)))


def test_warm_start_is_deterministic(rems):
    """The same problem gives the same dq whatever was solved before (warm start does not leak)."""
    q = np.array([0.01, 0.02, -0.01, 0.3, -0.2])
    F = np.array([3.0, 1.0, -2.0, 0.1, 0.0, 0.05])
    cold = AdmittanceSolver(rems).solve(q, F, 0.7, DT)
    warm = AdmittanceSolver(rems)
    rng = np.random.default_rng(1)
    for _ in range(20):
        warm.solve(q, rng.normal(size=6) * 50, 1.7, DT)
    np.testing.assert_allclose(warm.solve(q, F, 0.7, DT), cold, atol=1e-12)
    warm.reset()
    np.testing.assert_allclose(warm.solve(q, F, 0.7, DT), cold, atol=1e-12)


def test_weights_change_the_compromise(rems):
    """REMS cannot rotate about its tool axis: with torque about z, weighting decides the trade-off."""
    F = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    q = np.array([0.0, 0.0, 0.0, 0.3, 0.3])  # tilted: z-rotation couples into the joints
    plain = AdmittanceSolver(rems).solve_result(q, F, 1.0, DT)
    J = rems.jacobian(q)
    Wt = AdmittanceParams(weights=(10.0, 10.0, 10.0, 1.0, 1.0, 1.0))
    heavy = AdmittanceSolver(rems, Wt).solve_result(q, F, 1.0, DT)
    # translation weighted 10x: less tip translation than in the unweighted solution
    assert np.linalg.norm(J[:3] @ heavy.dq) < np.linalg.norm(J[:3] @ plain.dq)


def test_solve_result_fields_and_check(rems):
    solver = AdmittanceSolver(rems)
    r = solver.solve_result(rems.q_neutral, [100.0, 0, 0, 0, 0, 0], 1.0, DT)
    assert isinstance(r, SolveResult)
    assert r.backend == "boxqp" and r.status == "solved" and r.solve_time_s > 0
    assert r.dq[0] == pytest.approx(0.02)  # the velocity limit of x_stage
    for arr in (r.dq, r.lower, r.upper):
        assert not arr.flags.writeable
    r.check()
    bad = SolveResult(np.array([0.03, 0, 0, 0, 0]), "x", "solved", 0.0, 0.0, r.lower, r.upper)
    assert not bad.satisfies_bounds() and bad.bound_violation() == pytest.approx(0.01)
    with pytest.raises(SolverError, match="bound violated"):
        bad.check()


def test_returned_dq_is_a_fresh_array(rems):
    solver = AdmittanceSolver(rems)
    a = solver.solve(rems.q_neutral, [1.0, 0, 0, 0, 0, 0], 1.0, DT)
    a_saved = a.copy()
    a[:] = 7.0
    b = solver.solve(rems.q_neutral, [1.0, 0, 0, 0, 0, 0], 1.0, DT)
    np.testing.assert_allclose(b, a_saved, atol=1e-15)
    c = solver.solve(rems.q_neutral, [-1.0, 0, 0, 0, 0, 0], 1.0, DT)
    assert not np.shares_memory(b, c)


def test_empty_box_raises_with_backend_name(rems):
    solver = AdmittanceSolver(rems, backend="osqp")
    lo = np.full(5, 0.5)
    hi = np.full(5, 1.0)
    with pytest.raises(SolverError) as exc:
        solver.solve(rems.q_neutral, np.zeros(6), 1.0, DT, dq_lower=lo, dq_upper=hi)
    assert exc.value.backend == "osqp" and exc.value.status == "infeasible"
    assert "x_stage" in exc.value.constraint_set


@pytest.mark.parametrize(
    ("kwargs", "exc_type", "name"),
    [
        ({"q": [0, 0, np.nan, 0, 0]}, InputError, "q"),
        ({"q": np.zeros(4)}, InputError, "q"),
        ({"F_H": [0, 0, 0, np.inf, 0, 0]}, InputError, "F_H"),
        ({"F_H": np.zeros(3)}, InputError, "F_H"),
        ({"F_H": "abc"}, InputError, "F_H"),
        ({"sigma": -0.1}, ConfigError, "sigma"),
        ({"sigma": float("nan")}, ConfigError, "sigma"),
        ({"dt": 0.0}, ConfigError, "dt"),
        ({"dt": float("inf")}, ConfigError, "dt"),
        ({"J": np.full((6, 5), np.nan)}, InputError, "J"),
        ({"J": np.zeros((5, 6))}, InputError, "J"),
        ({"dq_lower": [0, 0, np.nan, 0, 0]}, InputError, "dq_lower"),
        ({"dq_upper": np.zeros(7)}, InputError, "dq_upper"),
    ],
)
def test_validation_names_the_signal(rems, kwargs, exc_type, name):
    solver = AdmittanceSolver(rems)
    args = {"q": np.zeros(5), "F_H": np.ones(6), "sigma": 1.0, "dt": DT}
    extra = {k: kwargs.pop(k) for k in ("J", "dq_lower", "dq_upper") if k in kwargs}
    args.update(kwargs)
    with pytest.raises(exc_type) as exc:
        solver.solve(args["q"], args["F_H"], args["sigma"], args["dt"], **extra)
    got = exc.value.signal if isinstance(exc.value, InputError) else exc.value.parameter
    assert got == name
    assert name in str(exc.value)


def test_numpy_scalars_and_lists_accepted(rems):
    solver = AdmittanceSolver(rems)
    a = solver.solve([0.0] * 5, [1.0, 0, 0, 0, 0, 0], np.float64(1.0), np.float32(0.002))
    b = solver.solve(np.zeros(5), np.array([1.0, 0, 0, 0, 0, 0]), 1, 0.002)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_backend_errors(rems):
    with pytest.raises(ConfigError) as exc:
        AdmittanceSolver(rems, backend="no_such_solver")
    assert exc.value.parameter == "backend"
    for name in available_backends():
        assert name in str(exc.value)
    import qpsolvers

    missing = [s for s in ("quadprog", "proxqp", "clarabel", "piqp") if s not in qpsolvers.available_solvers]
    if missing:
        with pytest.raises(ConfigError, match="pip install"):
            AdmittanceSolver(rems, backend=missing[0])
    with pytest.raises(ConfigError, match="model"):
        AdmittanceSolver("rems")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="params"):
        AdmittanceSolver(rems, params={"damping": 0.1})  # type: ignore[arg-type]


def test_backend_failure_raises_solver_error(rems):
    """An iteration limit far too small makes OSQP fail: SolverError with its status, never a partial dq."""
    solver = AdmittanceSolver(rems, backend="osqp", backend_options={"max_iter": 1, "refine": False})
    with pytest.raises(SolverError) as exc:
        solver.solve(rems.q_neutral, [50.0, -20, 10, 1, 1, 0], 1.0, DT)
    assert exc.value.backend == "osqp" and "solved" not in str(exc.value.status)


# -- property: no bound is ever violated ---------------------------------------------------------
_rems_solver: dict[str, AdmittanceSolver] = {}


def _solver(robot: str) -> AdmittanceSolver:
    if robot not in _rems_solver:
        _rems_solver[robot] = AdmittanceSolver(model(robot))
    return _rems_solver[robot]


unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    robot=st.sampled_from(["rems", "panda"]),
    u=st.lists(unit, min_size=7, max_size=7),
    force=st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3),
    torque=st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3),
    sigma=st.floats(0.0, 1.7),
    dt=st.sampled_from([0.001, 0.002, 0.01]),
)
def test_property_bounds_never_violated(robot, u, force, torque, sigma, dt):
    solver = _solver(robot)
    m = solver.model
    q = m.q_lower + np.array(u[: m.nv]) * (m.q_upper - m.q_lower)
    F = np.array(force + torque)
    r = solver.solve_result(q, F, sigma, dt)
    assert np.all(np.abs(r.dq) <= m.velocity_limits)
    q_next = q + r.dq * dt
    assert np.all(q_next <= m.q_upper + 1e-15) and np.all(q_next >= m.q_lower - 1e-15)
    assert r.satisfies_bounds(0.0)


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_named_problems_solve(problem):
    q, F, sigma, dt, extra = problem.args()
    r = AdmittanceSolver(model(problem.robot)).solve_result(q, F, sigma, dt, **extra)
    r.check()


def test_pass_through_extra_bounds_that_do_not_bind(rems):
    """Extra bounds that contain the free solution leave dq unchanged (SAFETY item 9)."""
    solver = AdmittanceSolver(rems)
    q = np.array([0.01, -0.01, 0.0, 0.1, 0.1])
    F = np.array([1.0, 0.5, -0.5, 0.02, 0.0, 0.0])
    free = solver.solve(q, F, 1.0, DT)
    window = solver.solve(q, F, 1.0, DT, dq_lower=free - 1e-3, dq_upper=free + 1e-3)
    np.testing.assert_allclose(window, free, atol=1e-15)


def test_extra_window_wins_when_binding(rems):
    solver = AdmittanceSolver(rems)
    F = np.array([20.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    dq_prev = np.zeros(5)
    a_dt = np.full(5, 0.001)  # acceleration window a_max * dt [m/s or rad/s]
    dq = solver.solve(rems.q_neutral, F, 1.0, DT, dq_lower=dq_prev - a_dt, dq_upper=dq_prev + a_dt)
    assert np.all(np.abs(dq - dq_prev) <= a_dt)
    assert dq[0] == pytest.approx(0.001)


@pytest.mark.parametrize("robot", ["rems", "panda"])
def test_braking_at_a_position_limit_in_closed_loop(robot):
    """Pushing at full force towards the limits for 6 s never crosses one (SAFETY item 10)."""
    m = model(robot)
    solver = AdmittanceSolver(m)
    q = np.array(m.q_neutral)
    F = np.array([100.0, -100.0, 100.0, 10.0, -10.0, 10.0])
    for _ in range(3000):  # 6 s: 50 mm of stage travel at 20 mm/s takes 2.5 s
        dq = solver.solve(q, F, 1.7, DT)
        q = m.integrate(q, dq, DT)
        assert m.within_limits(q, tol=1e-12)
    assert np.any(np.isclose(q, m.q_upper, atol=1e-9) | np.isclose(q, m.q_lower, atol=1e-9))


def test_outside_limits_never_moves_further_out(rems):
    solver = AdmittanceSolver(rems)
    q = np.array([0.055, -0.052, 0.0, 0.0, -0.6])
    for F in (np.array([50.0, -50.0, 0, 0, -5.0, 0]), np.array([-50.0, 50.0, 0, 0, 5.0, 0])):
        dq = solver.solve(q, F, 1.7, DT)
        assert dq[0] <= 0.0 and dq[1] >= 0.0 and dq[4] >= 0.0


def test_default_backend_is_compiled_boxqp(rems):
    assert AdmittanceSolver(rems).backend == "boxqp"
    assert AdmittanceSolver(rems, backend="daqp").backend == "daqp"
