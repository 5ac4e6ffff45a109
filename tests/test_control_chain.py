"""Compiled serial-chain kinematics (forcectl.admittance._chain) against Pinocchio and finite differences."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import InputError, ModelError

ROBOTS = ("rems", "panda", "ur5")


def load(name: str) -> RobotModel:
    return RobotModel.rems() if name == "rems" else RobotModel.from_example_robot_data(name)


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request) -> RobotModel:
    return load(request.param)


def test_bundled_and_example_robots_use_the_kernels(robot):
    assert robot.compiled


def test_every_frame_matches_pinocchio_on_random_configurations(robot):
    pm = robot.pinocchio_model()
    pd = pm.createData()
    rng = np.random.default_rng(7)
    for _ in range(40):
        q = rng.uniform(-np.pi, np.pi, robot.nq)
        pin.forwardKinematics(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        for frame in robot.frame_names:
            p, R = robot.frame_pose(q, frame)
            M = pd.oMf[pm.getFrameId(frame)]
            np.testing.assert_allclose(p, M.translation, atol=1e-12, rtol=0)
            np.testing.assert_allclose(R, M.rotation, atol=1e-12, rtol=0)
        J_ref = pin.computeFrameJacobian(pm, pd, q, pm.getFrameId(robot.tool_frame), pin.LOCAL_WORLD_ALIGNED)
        p, R, J = robot.tip_and_jacobian(q)
        np.testing.assert_allclose(J, J_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(robot.jacobian(q), J_ref, atol=1e-12, rtol=0)
        p_t, R_t = robot.tool_pose(q)
        np.testing.assert_array_equal(p_t, p)
        np.testing.assert_array_equal(R_t, R)
        # a proper rotation
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_jacobian_matches_central_differences(robot):
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, robot.nq)
        p0, R0, J = robot.tip_and_jacobian(q)
        for i in range(robot.nv):
            e = np.zeros(robot.nq)
            e[i] = h
            pp, Rp = robot.tool_pose(q + e)
            pm_, Rm = robot.tool_pose(q - e)
            np.testing.assert_allclose((pp - pm_) / (2 * h), J[:3, i], atol=1e-8)
            # angular velocity: (dR/dq_i) R^T is skew([w])
            W = ((Rp - Rm) / (2 * h)) @ R0.T
            np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=1e-8)


def test_fresh_arrays_every_call(robot):
    q = np.array(robot.q_neutral)
    p1, R1 = robot.tool_pose(q)
    p1_copy, R1_copy = p1.copy(), R1.copy()
    p1[:] = 99.0
    p2, R2 = robot.tool_pose(q + 0.01)
    assert p2 is not p1 and R2 is not R1
    robot.frame_pose(q, robot.frame_names[-1])
    np.testing.assert_array_equal(robot.tool_pose(q)[0], p1_copy)
    np.testing.assert_array_equal(robot.tool_pose(q)[1], R1_copy)


def test_input_forms_and_validation():
    m = RobotModel.rems()
    q = np.array(m.q_neutral) + 0.01
    p, R = m.tool_pose(q)
    ro = q.copy()
    ro.setflags(write=False)
    for form in (list(q), tuple(q), ro, np.stack([q, q])[0]):
        np.testing.assert_array_equal(m.tool_pose(form)[0], p)
    strided = np.zeros(10)
    strided[::2] = q
    np.testing.assert_array_equal(m.tool_pose(strided[::2])[0], p)
    bad = q.copy()
    bad[2] = np.nan
    for call in (m.tool_pose, m.tip_and_jacobian, m.jacobian, lambda x: m.frame_pose(x, "wrist_sensor")):
        with pytest.raises(InputError, match="q"):
            call(bad)
        with pytest.raises(InputError, match="q"):
            call(q[:4])
    with pytest.raises(ModelError, match="unknown frame"):
        m.frame_pose(q, "nope")
    with pytest.raises(ModelError, match="unknown frame"):
        m.frame_pose(q, 3)  # type: ignore[arg-type]


def test_unsupported_joint_falls_back_to_pinocchio():
    """A continuous joint (nq = 2, nv = 1) is not covered by the kernels: Pinocchio answers."""
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])), "j1")
    j2 = model.addJoint(j1, pin.JointModelRUBY(), pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.0])), "j2")
    model.addFrame(pin.Frame("tip", j2, 0, pin.SE3(np.eye(3), np.array([0.2, 0.0, 0.0])), pin.FrameType.OP_FRAME))
    m = RobotModel(model, "tip", velocity_limits=[1.0, 1.0])
    assert not m.compiled
    q = np.array([0.3, np.cos(0.4), np.sin(0.4)])
    data = model.createData()
    J_ref = pin.computeFrameJacobian(model, data, q, model.getFrameId("tip"), pin.LOCAL_WORLD_ALIGNED)
    p, R, J = m.tip_and_jacobian(q)
    np.testing.assert_allclose(p, data.oMf[model.getFrameId("tip")].translation, atol=1e-15)
    np.testing.assert_allclose(J, J_ref, atol=1e-15)
    np.testing.assert_allclose(m.tool_pose(q)[0], p, atol=1e-15)


def test_unaligned_joints_match_pinocchio():
    axis_r = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    axis_p = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    rot = pin.utils.rpyToMatrix(0.2, -0.4, 0.9)
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelPrismaticUnaligned(axis_p), pin.SE3(rot, np.array([0.1, 0.0, 0.2])), "p")
    j2 = model.addJoint(j1, pin.JointModelRevoluteUnaligned(axis_r), pin.SE3(rot.T, np.array([0.0, 0.3, 0.0])), "r")
    j3 = model.addJoint(j2, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0.25, 0.0, 0.0])), "ry")
    model.addFrame(pin.Frame("tip", j3, 0, pin.SE3(rot, np.array([0.0, 0.0, 0.15])), pin.FrameType.OP_FRAME))
    m = RobotModel(model, "tip", velocity_limits=[1.0, 1.0, 1.0])
    assert m.compiled
    data = model.createData()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-2, 2, 3)
        J_ref = pin.computeFrameJacobian(model, data, q, model.getFrameId("tip"), pin.LOCAL_WORLD_ALIGNED)
        p, R, J = m.tip_and_jacobian(q)
        M = data.oMf[model.getFrameId("tip")]
        np.testing.assert_allclose(p, M.translation, atol=1e-12, rtol=0)
        np.testing.assert_allclose(R, M.rotation, atol=1e-12, rtol=0)
        np.testing.assert_allclose(J, J_ref, atol=1e-12, rtol=0)


_SCRIPT = """
import json, numpy as np
from forcectl.admittance import RobotModel
m = RobotModel.from_example_robot_data("panda")
q = np.array(m.q_neutral) + 0.1
p, R, J = m.tip_and_jacobian(q)
print(json.dumps([p.tolist(), R.tolist(), J.tolist(), m.frame_pose(q, "panda_link3")[0].tolist()]))
"""


def test_interpreted_kernels_give_the_same_values():
    """NUMBA_DISABLE_JIT=1 runs the same kernels as Python: same numbers up to rounding."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, check=True)
    p, R, J, p3 = (np.array(a) for a in json.loads(out.stdout))
    m = RobotModel.from_example_robot_data("panda")
    q = np.array(m.q_neutral) + 0.1
    p_c, R_c, J_c = m.tip_and_jacobian(q)
    np.testing.assert_allclose(p, p_c, atol=1e-15, rtol=0)
    np.testing.assert_allclose(R, R_c, atol=1e-15, rtol=0)
    np.testing.assert_allclose(J, J_c, atol=1e-15, rtol=0)
    np.testing.assert_allclose(p3, m.frame_pose(q, "panda_link3")[0], atol=1e-15, rtol=0)


def test_kernel_tables_give_the_same_values_from_compiled_code():
    from forcectl._jit import njit
    from forcectl.admittance._chain import frame_jacobian_kernel, frame_pose_kernel

    @njit
    def caller(q, tab, G, row, p, R, J):  # another kernel calling the kinematics
        ok = frame_pose_kernel(q, tab, G, row, p, R)
        return ok and frame_jacobian_kernel(q, tab, G, row, p, R, J)

    m = RobotModel.from_example_robot_data("ur5")
    q = np.array(m.q_neutral) + 0.2
    tab, G, row = m.kernel_tables()
    p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, m.nv))
    assert caller(q, tab, G, row, p, R, J)
    p_ref, R_ref, J_ref = m.tip_and_jacobian(q)
    np.testing.assert_array_equal(p, p_ref)
    np.testing.assert_array_equal(R, R_ref)
    np.testing.assert_array_equal(J, J_ref)
    tab, G, row = m.kernel_tables("shoulder_link")
    assert frame_pose_kernel(q, tab, G, row, p, R)
    np.testing.assert_array_equal(p, m.frame_pose(q, "shoulder_link")[0])
    bad = q.copy()
    bad[0] = np.nan
    assert not frame_pose_kernel(bad, tab, G, row, p, R)
    with pytest.raises(ModelError, match="unknown frame"):
        m.kernel_tables("nope")
