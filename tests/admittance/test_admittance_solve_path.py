"""``AdmittanceSolver.solve``'s one validated path: inputs of the kernel's kinds are solved by one compiled call,
any other input is validated in full, and both give the same answer; ``solve_result`` reports what was enforced.
"""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.errors import ConfigError, InputError

DT = 0.002


@pytest.fixture(scope="module")
def rems() -> RobotModel:
    return RobotModel.rems()


def _ticks(model: RobotModel, n: int = 12):
    rng = np.random.default_rng(5)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    out = []
    for _ in range(n):
        q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
        F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
        c = rng.normal(size=model.nv) * 0.005
        out.append((q, F, c - 0.02, c + 0.02))
    return out


def test_other_kinds_of_input_give_the_same_dq_bit_for_bit(rems):
    """Lists, read-only arrays and float32 go other ways in; the warm-started sequence of answers is the same."""
    fast, other = AdmittanceSolver(rems), AdmittanceSolver(rems)
    for q, F, lo, hi in _ticks(rems):
        J = rems.jacobian(q)
        lo_ro, hi_ro = lo.copy(), hi.copy()
        lo_ro.setflags(write=False)
        hi_ro.setflags(write=False)
        a = fast.solve(q, F, 1.7, DT, dq_lower=lo_ro, dq_upper=hi_ro, J=J)
        b = other.solve(q.tolist(), F.tolist(), 1.7, DT, dq_lower=lo.tolist(), dq_upper=hi.tolist(), J=J.tolist())
        np.testing.assert_array_equal(a, b)


def test_solve_result_reports_the_rows_as_float64_copies(rems):
    """Rows given as integer lists: the result's rows are read-only float64 copies, status solved, no relaxation."""
    solver = AdmittanceSolver(rems)
    q = np.array(rems.q_neutral, dtype=np.float64)
    F = np.array([5.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    A = [[1, 0, 0, 0, 0]]
    b = [-1]
    res = solver.solve_result(q, F, 1.0, DT, A_ineq=A, b_ineq=b)
    assert res.status == "solved" and res.relaxation == 0.0
    assert res.A_ineq is not None and res.b_ineq is not None
    assert res.A_ineq.dtype == np.float64 and res.b_ineq.dtype == np.float64
    np.testing.assert_array_equal(res.A_ineq, np.array(A, dtype=np.float64))
    np.testing.assert_array_equal(res.b_ineq, np.array(b, dtype=np.float64))
    assert not res.A_ineq.flags.writeable and not res.b_ineq.flags.writeable
    assert res.row_violation() <= 1e-12
    plain = solver.solve_result(q, F, 1.0, DT)  # without rows: none reported, whatever the previous solve had
    assert plain.A_ineq is None and plain.b_ineq is None


def test_solve_result_after_a_relaxation_reports_it_and_the_next_solve_does_not(rems):
    """A retreat the box cannot give is relaxed; the next exact solve reports status solved again."""
    solver = AdmittanceSolver(rems)
    q = np.array(rems.q_neutral, dtype=np.float64)
    F = np.zeros(6)
    J = rems.jacobian(q)
    A = J[:1].copy()  # the tip's x velocity
    big = np.array([10.0])  # a retreat at 10 m/s along x: beyond every joint's velocity limit
    relaxed = solver.solve_result(q, F, 1.0, DT, J=J, A_ineq=A, b_ineq=big)
    assert relaxed.status == "relaxed: retreat" and 0.0 < relaxed.relaxation <= 1.0
    assert relaxed.b_ineq is not None and relaxed.b_ineq[0] < big[0]
    exact = solver.solve_result(q, F, 1.0, DT, J=J, A_ineq=A, b_ineq=np.array([-1.0]))
    assert exact.status == "solved" and exact.relaxation == 0.0
    assert exact.b_ineq is not None and exact.b_ineq[0] == -1.0


@pytest.mark.parametrize(
    ("kwargs", "error", "name"),
    [
        ({"q": "00000"}, InputError, "q"),
        ({"F_H": [1.0, 2.0]}, InputError, "F_H"),
        ({"F_H": [np.nan, 0, 0, 0, 0, 0]}, InputError, "F_H"),
        ({"sigma": -1.0}, ConfigError, "sigma"),
        ({"dt": 0.0}, ConfigError, "dt"),
        ({"dq_lower": np.zeros(3)}, InputError, "dq_lower"),
        ({"J": np.zeros((6, 3))}, InputError, "J"),
    ],
)
def test_a_bad_input_is_named_whichever_way_it_came_in(rems, kwargs, error, name):
    solver = AdmittanceSolver(rems)
    args = {"q": np.array(rems.q_neutral, dtype=np.float64), "F_H": np.zeros(6), "sigma": 1.0, "dt": DT}
    args.update(kwargs)
    extra = {k: args.pop(k) for k in ("dq_lower", "J") if k in args}
    with pytest.raises(error) as info:
        solver.solve(args["q"], args["F_H"], args["sigma"], args["dt"], **extra)
    assert name in str(info.value)
