"""Pickle and deepcopy of the HAL classes whose kernels write a state array.

The default copy (no ``__setstate__``): after a copy the original and the copy
run independently, each gives what an uncopied object driven the same way gives,
and what they hand out stays read-only.
"""

import copy
import pickle

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.hal import SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor, WrenchSample
from forcectl.hal.estimation import ForceEstimator
from forcectl.hal.wrench import WrenchModel

MODEL = RobotModel.rems()
COPIES = {
    "pickle": lambda obj: pickle.loads(pickle.dumps(obj)),
    "deepcopy": copy.deepcopy,
}


# ---------------------------------------------------------------------------------------------- robot
def _drive_robot(robot, k0, k1):
    """Steps k0..k1-1: a command every other step, a reading every step; returns (true q, reading q, dq)."""
    out = []
    for k in range(k0, k1):
        if k % 2 == 0:
            robot.command_velocity(0.2 * np.sin(0.01 * k + np.arange(robot._nq)), robot.t)
        robot.advance(1e-3)
        js = robot.read_state()
        out.append((robot.true_q.copy(), robot.true_state.dq.copy(), js.q.copy(), js.dq.copy()))
    return out


@pytest.mark.parametrize("how", COPIES)
def test_robot_copy_keeps_working_independently(how):
    ref = SimulatedREMS(MODEL, seed=3)
    a = SimulatedREMS(MODEL, seed=3)
    _drive_robot(ref, 0, 100)
    _drive_robot(a, 0, 100)
    assert a.true_state.seq == -1  # a cached snapshot exists when copying
    b = COPIES[how](a)
    assert not b.true_q.flags.writeable and not b.true_state.q.flags.writeable
    np.testing.assert_array_equal(b.true_q, a.true_q)
    np.testing.assert_array_equal(b.true_state.dq, a.true_state.dq)
    r_ref = _drive_robot(ref, 100, 700)  # past the end of the 256-row ring blocks
    r_b = _drive_robot(b, 100, 700)  # the copy first, then the original: they share nothing
    r_a = _drive_robot(a, 100, 700)
    for got in (r_a, r_b):
        for x, y in zip(got, r_ref, strict=True):
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(u, v)
    assert np.any(b.true_q != 0.0)


# ---------------------------------------------------------------------------------------------- sensors
def _drive_sensor(sensor, k0, k1):
    out = []
    for k in range(k0, k1):
        t = k * 1e-3
        s = sensor.set_truth(t, np.array([1.0, -2.0, 3.0, 0.01, 0.02, -0.03]) * np.sin(3.0 * t))
        out.append(None if s is None else (s.t, s.seq, s.wrench.copy(), s.status))
    return out


@pytest.mark.parametrize("how", COPIES)
@pytest.mark.parametrize("cls", [SimulatedWristSensor, SimulatedDrillSensor])
def test_sensor_copy_keeps_working_independently(how, cls):
    ref, a = cls(seed=5), cls(seed=5)
    _drive_sensor(ref, 0, 50)
    _drive_sensor(a, 0, 50)
    b = COPIES[how](a)
    assert not b.noise_std.flags.writeable and not b.bias_drift.flags.writeable
    assert not b.resolution.flags.writeable and not b.calibrated_range.flags.writeable
    np.testing.assert_array_equal(b.calibrated_range, a.calibrated_range)
    np.testing.assert_array_equal(b.bias, a.bias)
    r_ref = _drive_sensor(ref, 50, 400)
    r_b = _drive_sensor(b, 50, 400)
    r_a = _drive_sensor(a, 50, 400)
    for got, sensor in ((r_a, a), (r_b, b)):
        for x, y in zip(got, r_ref, strict=True):
            assert x[0] == y[0] and x[1] == y[1] and x[3] == y[3]
            np.testing.assert_array_equal(x[2], y[2])
        np.testing.assert_array_equal(sensor.bias, ref.bias)
    b.tare()  # the copied tare history
    ref.tare()
    np.testing.assert_array_equal(b.tare_offset, ref.tare_offset)


# ---------------------------------------------------------------------------------------------- estimator
def _tared(filt):
    wm = WrenchModel(MODEL)
    q0 = MODEL.q_neutral.copy()
    est = ForceEstimator(MODEL, filter=filt)
    w0 = wm.wrist(q0, np.zeros(6), np.zeros(3))
    est.tare(q0, WrenchSample("wrist", 0, 0, w0, "wrist_sensor"), WrenchSample("drill", 0, 0, np.zeros(6), "tool_tip"))
    return est, w0


def _drive_estimator(est, w0, k0, k1):
    rng = np.random.default_rng(k0)
    out = []
    for k in range(k0, k1):
        q = MODEL.q_lower + (MODEL.q_upper - MODEL.q_lower) * rng.random(5)
        w = WrenchSample("wrist", k / 200, k, w0 + rng.standard_normal(6), "wrist_sensor")
        d = WrenchSample("drill", k / 200, k, rng.standard_normal(6), "tool_tip")
        e = est.update(k / 200, q, w, d)
        e2 = est.update(k / 200 + 0.002, q, w, d)  # the same samples again: nothing new
        out.append((e.F_H, e.F_T, e2.F_H, e2.F_T, e.wrist_seq, e.drill_seq))
    return out


@pytest.mark.parametrize("how", COPIES)
@pytest.mark.parametrize("filt", ["kalman", "lowpass", "none"])
def test_estimator_copy_keeps_working_independently(how, filt):
    ref, w0 = _tared(filt)
    a, _ = _tared(filt)
    _drive_estimator(ref, w0, 1, 20)
    _drive_estimator(a, w0, 1, 20)
    b = COPIES[how](a)
    r_ref = _drive_estimator(ref, w0, 20, 60)
    r_b = _drive_estimator(b, w0, 20, 60)
    r_a = _drive_estimator(a, w0, 20, 60)
    for got in (r_a, r_b):
        for x, y in zip(got, r_ref, strict=True):
            for u, v in zip(x[:4], y[:4], strict=True):
                np.testing.assert_array_equal(u, v)
            assert x[4:] == y[4:]
