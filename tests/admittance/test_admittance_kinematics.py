"""RobotModel: URDF loading, frames, Jacobian against finite differences, state protection."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import forcectl.admittance as adm
from forcectl.admittance import RobotModel
from forcectl.admittance.robots import EXAMPLE_ROBOTS, rems_urdf_path
from forcectl.errors import InputError, ModelError


@pytest.fixture(scope="module")
def rems() -> RobotModel:
    return RobotModel.rems()


@pytest.fixture(scope="module", params=["rems", "panda", "ur5"])
def any_model(request) -> RobotModel:
    if request.param == "rems":
        return RobotModel.rems()
    return RobotModel.from_example_robot_data(request.param)


def random_q(model: RobotModel, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
    lo = np.where(np.isfinite(model.q_lower), model.q_lower, -np.pi)
    hi = np.where(np.isfinite(model.q_upper), model.q_upper, np.pi)
    span = hi - lo
    return rng.uniform(lo + margin * span, hi - margin * span)


def test_all_names_resolve():
    for name in adm.__all__:
        assert hasattr(adm, name), name


def test_rems_structure(rems):
    assert rems.nq == rems.nv == 5
    assert rems.joint_names == ("x_stage", "y_stage", "z_stage", "roll", "tilt")
    assert rems.tool_frame == "tool_tip"
    assert rems.sensor_frame == "wrist_sensor"
    np.testing.assert_array_equal(rems.q_lower, [-0.05, -0.05, -0.05, -0.5236, -0.5236])
    np.testing.assert_array_equal(rems.q_upper, [0.05, 0.05, 0.05, 0.5236, 0.5236])
    np.testing.assert_array_equal(rems.velocity_limits, [0.02, 0.02, 0.02, 0.25, 0.25])
    # neutral: the middle of every range
    np.testing.assert_allclose(rems.q_neutral, 0.5 * (rems.q_lower + rems.q_upper), atol=1e-12)


def test_rems_neutral_points_down_with_tip_015_below_last_joint(rems):
    p, R = rems.tool_pose(rems.q_neutral)
    tool_axis = R[:, 2]  # the tip lies along -z of the tool frame
    np.testing.assert_allclose(tool_axis, [0, 0, 1], atol=1e-12)
    # tip below the tilt joint by 0.15 m in world -z
    model = rems.pinocchio_model()
    data = model.createData()
    pin.forwardKinematics(model, data, np.array(rems.q_neutral))
    tilt_origin = data.oMi[model.getJointId("tilt")].translation
    np.testing.assert_allclose(p - tilt_origin, [0, 0, -0.15], atol=1e-12)
    # the sensor is between the tilt joint and the tip
    ps, _ = rems.frame_pose(rems.q_neutral, "wrist_sensor")
    assert tilt_origin[2] > ps[2] > p[2]


def test_rems_tilted_tip_stays_015_from_last_joint(rems, rng_seed=3):
    rng = np.random.default_rng(rng_seed)
    model = rems.pinocchio_model()
    data = model.createData()
    for _ in range(10):
        q = random_q(rems, rng)
        pin.forwardKinematics(model, data, q)
        tilt_origin = data.oMi[model.getJointId("tilt")].translation
        p, _ = rems.tool_pose(q)
        assert np.linalg.norm(p - tilt_origin) == pytest.approx(0.15, abs=1e-12)


def test_example_robots(any_model):
    m = any_model
    assert m.q_neutral.shape == (m.nq,)
    assert m.within_limits(m.q_neutral)
    J = m.jacobian(m.q_neutral)
    assert J.shape == (6, m.nv)
    assert np.linalg.matrix_rank(J) == min(6, m.nv)


def test_example_robot_sizes_and_default_frames():
    panda = RobotModel.from_example_robot_data("panda")
    assert panda.nv == 7 and panda.tool_frame == "panda_hand"
    ur5 = RobotModel.from_example_robot_data("ur5")
    assert ur5.nv == 6 and ur5.tool_frame == "tool0"
    assert set(EXAMPLE_ROBOTS) >= {"panda", "ur5"}


def test_unknown_robot_lists_known():
    with pytest.raises(ModelError) as exc:
        RobotModel.from_example_robot_data("r2d2")
    assert "panda" in str(exc.value) and "ur5" in str(exc.value)


def test_unknown_frame_lists_valid_frames(rems):
    with rems_urdf_path() as path:
        with pytest.raises(ModelError) as exc:
            RobotModel.from_urdf(path, "no_such_frame")
    assert "tool_tip" in str(exc.value) and "wrist_sensor" in str(exc.value)
    with pytest.raises(ModelError, match="tool_tip"):
        rems.frame_pose(rems.q_neutral, "nope")
    with pytest.raises(ModelError):
        RobotModel.from_example_robot_data("ur5", tool_frame="flange_that_does_not_exist")


def test_missing_urdf_names_file(tmp_path):
    with pytest.raises(ModelError, match="missing.urdf"):
        RobotModel.from_urdf(tmp_path / "missing.urdf", "tool_tip")


def test_limit_overrides_and_validation():
    v = [0.01, 0.01, 0.01, 0.1, 0.1]
    m = RobotModel.rems(velocity_limits=v)
    np.testing.assert_array_equal(m.velocity_limits, v)
    with pytest.raises(ModelError, match="velocity"):
        RobotModel.rems(velocity_limits=[0.01, 0.01, 0.0, 0.1, 0.1])
    with pytest.raises(ModelError, match="lower <= upper"):
        RobotModel.rems(q_lower=[0.1, -0.05, -0.05, -0.5, -0.5])
    with pytest.raises(ModelError, match="shape"):
        RobotModel.rems(q_upper=[0.1, 0.1])


def test_arrays_read_only_and_copies(rems):
    for arr in (rems.q_lower, rems.q_upper, rems.velocity_limits, rems.q_neutral):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 1.0
    q = np.array(rems.q_neutral)
    p1, R1, J1 = rems.tip_and_jacobian(q)
    p1_saved, R1_saved = p1.copy(), R1.copy()
    q2 = q + np.array([0.01, 0.02, -0.01, 0.2, -0.1])
    rems.tip_and_jacobian(q2)  # must not alter the arrays handed out before
    np.testing.assert_array_equal(p1, p1_saved)
    np.testing.assert_array_equal(R1, R1_saved)
    p1[0] = 99.0  # and changing them does not change the model
    np.testing.assert_array_equal(rems.tool_pose(q)[0], p1_saved)
    # the Pinocchio model handed out is a copy
    pm = rems.pinocchio_model()
    pm.velocityLimit[:] = 0.0
    assert np.all(rems.velocity_limits > 0)


def test_tip_and_jacobian_matches_separate_calls(any_model):
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = random_q(any_model, rng)
        p, R, J = any_model.tip_and_jacobian(q)
        p2, R2 = any_model.tool_pose(q)
        np.testing.assert_allclose(p, p2, atol=1e-14)
        np.testing.assert_allclose(R, R2, atol=1e-14)
        np.testing.assert_allclose(J, any_model.jacobian(q), atol=1e-14)


def test_jacobian_matches_finite_differences(any_model):
    """Linear rows: d p / d q; angular rows: log3(R(q + h e_i) R(q)^T) / h (world axes)."""
    rng = np.random.default_rng(12345)
    h = 1e-6
    for _ in range(8):
        q = random_q(any_model, rng)
        J = any_model.jacobian(q)
        p0, R0 = any_model.tool_pose(q)
        J_fd = np.empty_like(J)
        for i in range(any_model.nv):
            e = np.zeros(any_model.nv)
            e[i] = h
            p_plus, R_plus = any_model.tool_pose(any_model.integrate(q, e, 1.0))
            p_minus, R_minus = any_model.tool_pose(any_model.integrate(q, -e, 1.0))
            J_fd[:3, i] = (p_plus - p_minus) / (2 * h)
            J_fd[3:, i] = (pin.log3(R_plus @ R0.T) - pin.log3(R_minus @ R0.T)) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_integrate(rems):
    q = np.array(rems.q_neutral)
    dq = np.array([0.01, -0.02, 0.005, 0.1, -0.2])
    np.testing.assert_allclose(rems.integrate(q, dq, 0.002), q + dq * 0.002, atol=1e-15)


def test_validation_names_signal(rems):
    with pytest.raises(InputError, match="signal q") as exc:
        rems.tool_pose([0.0, np.nan, 0.0, 0.0, 0.0])
    assert exc.value.element == 1
    with pytest.raises(InputError, match="signal q"):
        rems.jacobian(np.zeros(4))
    with pytest.raises(InputError, match="signal dq"):
        rems.integrate(rems.q_neutral, [0, 0, np.inf, 0, 0], 0.002)


def test_within_limits(rems):
    assert rems.within_limits(rems.q_neutral)
    assert not rems.within_limits([0.06, 0, 0, 0, 0])
    assert rems.within_limits([0.0505, 0, 0, 0, 0], tol=1e-3)
