"""Joint limits as QP box bounds: formulas, the out-of-range rule, the empty-box rule."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.admittance import JointLimits, RobotModel
from forcectl.errors import ConfigError, InputError, ModelError, SolverError

DT = 0.002  # control period [s]


@pytest.fixture(scope="module")
def limits() -> JointLimits:
    return RobotModel.rems().limits


def test_inside_far_from_limits_gives_velocity_box(limits):
    lo, hi = limits.bounds(np.zeros(5), DT)
    np.testing.assert_array_equal(hi, limits.velocity)
    np.testing.assert_array_equal(lo, -limits.velocity)


def test_near_a_limit_position_bound_wins(limits):
    q = np.array([0.05 - 1e-5, -0.05 + 2e-5, 0.0, 0.5236 - 1e-4, 0.0])
    lo, hi = limits.bounds(q, DT)
    assert hi[0] == pytest.approx(1e-5 / DT)  # 5 mm/s < 20 mm/s
    assert lo[1] == pytest.approx(-2e-5 / DT)
    assert hi[3] == pytest.approx(1e-4 / DT)
    # q + dq dt stays inside for every dq in the box
    for dq in (lo, hi):
        q_next = q + dq * DT
        assert np.all(q_next <= limits.q_upper + 1e-15) and np.all(q_next >= limits.q_lower - 1e-15)


def test_outside_limits_never_demands_a_jump(limits):
    """Beyond the upper limit: may stand still or move back in, never further out."""
    q = np.array([0.07, -0.08, 0.0, 0.0, 0.6])
    lo, hi = limits.bounds(q, DT)
    assert hi[0] == 0.0 and lo[0] == -limits.velocity[0]  # back in at up to v_max
    assert lo[1] == 0.0 and hi[1] == limits.velocity[1]
    assert hi[4] == 0.0 and lo[4] == -limits.velocity[4]
    assert np.all(lo <= 0.0) and np.all(hi >= 0.0)  # zero is always admissible


def test_extra_bounds_intersect(limits):
    xl = np.array([-1.0, 0.001, -np.inf, -0.1, -0.3])
    xu = np.array([0.005, 1.0, np.inf, 0.1, 0.3])
    lo, hi = limits.bounds(np.zeros(5), DT, dq_lower=xl, dq_upper=xu)
    np.testing.assert_array_equal(lo, np.maximum(-limits.velocity, xl))
    np.testing.assert_array_equal(hi, np.minimum(limits.velocity, xu))


def test_empty_box_raises_solver_error_naming_joint(limits):
    # the extra window [0.03, 0.04] m/s lies above the 0.02 m/s velocity limit of y_stage
    xl = np.array([-np.inf, 0.03, -np.inf, -np.inf, -np.inf])
    xu = np.array([np.inf, 0.04, np.inf, np.inf, np.inf])
    with pytest.raises(SolverError) as exc:
        limits.bounds(np.zeros(5), DT, dq_lower=xl, dq_upper=xu)
    assert exc.value.status == "infeasible"
    assert "y_stage" in exc.value.constraint_set and "dq_lower/dq_upper" in exc.value.constraint_set


def test_extra_bound_validation(limits):
    with pytest.raises(InputError, match="dq_lower") as exc:
        limits.bounds(np.zeros(5), DT, dq_lower=[0, 0, np.nan, 0, 0])
    assert exc.value.element == 2
    with pytest.raises(InputError, match="dq_upper"):
        limits.bounds(np.zeros(5), DT, dq_upper=[0, 0, -np.inf, 0, 0])
    with pytest.raises(InputError, match="dq_lower"):
        limits.bounds(np.zeros(5), DT, dq_lower=[np.inf, 0, 0, 0, 0])
    with pytest.raises(InputError, match="dq_upper"):
        limits.bounds(np.zeros(5), DT, dq_upper=np.zeros(3))
    with pytest.raises(ConfigError, match="dt"):
        limits.bounds(np.zeros(5), 0.0)
    with pytest.raises(InputError, match="signal q"):
        limits.bounds(np.zeros(6), DT)


def test_violation(limits):
    q = np.zeros(5)
    dq = np.array([0.03, 0.0, -0.025, 0.0, 0.25])
    np.testing.assert_allclose(limits.violation(q, dq, DT), [0.01, 0, 0.005, 0, 0], atol=1e-15)


def test_unbounded_joint_keeps_velocity_limit():
    lim = JointLimits(("a", "b"), [-np.inf, -1.0], [np.inf, 1.0], [2.0, 3.0], [0, 1], 2)
    lo, hi = lim.bounds([1e6, 0.0], 0.01)
    np.testing.assert_array_equal(lo, [-2.0, -3.0])
    np.testing.assert_array_equal(hi, [2.0, 3.0])


def test_joint_without_scalar_position():
    # velocity coordinate 1 has no position coordinate (q index -1): no position bound
    lim = JointLimits(("a", "b"), [-1.0, -np.inf], [1.0, np.inf], [2.0, 3.0], [0, -1], 3)
    lo, hi = lim.bounds([0.999, 123.0, -5.0], 0.01)
    assert hi[0] == pytest.approx(0.1) and (lo[1], hi[1]) == (-3.0, 3.0)
    with pytest.raises(ModelError, match="infinite"):
        JointLimits(("a",), [-1.0], [1.0], [2.0], [-1], 2)


def test_limits_arrays_read_only(limits):
    for arr in (limits.q_lower, limits.q_upper, limits.velocity, limits.q_index):
        assert not arr.flags.writeable
