"""The compiled kernels of the simulated hardware, estimation and surgeon against NumPy references.

Each reference is the model written out with NumPy in the test (or Pinocchio-free
matrix forms of the same filter), independent of the kernel's loops.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import ConfigError, InputError
from forcectl.hal import SimulatedREMS, SimulatedWristSensor, WrenchSample
from forcectl.hal.estimation import ForceEstimator, estimator_measure
from forcectl.hal.filters import SteadyStateKalman, kalman_step
from forcectl.hal.sim_rems import rems_advance, rems_command
from forcectl.hal.sim_sensors import SimulatedForceSensor
from forcectl.hal.wrench import WrenchModel, rotate_wrench, sensor_truth, transport_wrench, wrist_truth_into

MODEL = RobotModel.rems()


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# -- SimulatedREMS ------------------------------------------------------------------------------------


def reference_advance(q, dq, u, lo, hi, vmax, h, tau, stopped):
    """The exact first-order lag step and the hardware limits, vectorised."""
    a = math.exp(-h / tau)
    diff = dq - u
    q = q + u * h + diff * (tau * (1.0 - a))
    dq = np.clip(u + diff * a, -vmax, vmax)
    at_lo, at_hi = q <= lo, q >= hi
    q = np.clip(q, lo, hi)
    dq[at_lo & (dq < 0)] = 0.0
    dq[at_hi & (dq > 0)] = 0.0
    if stopped:
        dq[np.abs(dq) < 1e-9] = 0.0
    return q, dq


@pytest.mark.parametrize("stopped", [False, True])
def test_rems_advance_matches_the_vectorised_model(stopped):
    rng = np.random.default_rng(0)
    lo, hi, vmax = (np.asarray(x, dtype=np.float64) for x in (MODEL.q_lower, MODEL.q_upper, MODEL.velocity_limits))
    lim = np.ascontiguousarray(np.stack((lo, hi, vmax)))
    for _ in range(300):
        q = lo + (hi - lo) * rng.uniform(-0.05, 1.05, 5)  # some outside: the limits act
        q = np.clip(q, lo, hi)
        dq = vmax * rng.uniform(-1.5, 1.5, 5)
        if stopped:
            dq[rng.random(5) < 0.3] *= 1e-12  # below the brake threshold
        u = vmax * rng.uniform(-1.2, 1.2, 5)
        h = float(rng.choice([1e-3, 4e-3, 0.05]))
        ref_q, ref_dq = reference_advance(q, dq, u, lo, hi, vmax, h, 0.01, stopped)
        X = np.zeros((3, 2, 5))
        X[1] = q, dq
        rems_advance(X, 1, 2, u.copy(), lim, h, 0.01, stopped, False)
        np.testing.assert_allclose(X[2, 0], ref_q, rtol=1e-15, atol=1e-18)
        np.testing.assert_allclose(X[2, 1], ref_dq, rtol=1e-15, atol=1e-18)
        np.testing.assert_array_equal(X[1], np.stack((q, dq)))  # the source row is left alone
        rems_advance(X, 1, 1, u.copy(), lim, h, 0.01, stopped, False)  # in place
        np.testing.assert_array_equal(X[1], X[2])


def test_rems_advance_watchdog_zeroes_a_stale_command():
    lim = np.ascontiguousarray(np.stack((MODEL.q_lower, MODEL.q_upper, MODEL.velocity_limits)))
    X = np.zeros((1, 2, 5))
    X[0, 0] = MODEL.q_neutral
    u = np.full(5, 0.01)
    rems_advance(X, 0, 0, u, lim, 1e-3, 0.01, False, True)
    np.testing.assert_array_equal(u, 0.0)
    np.testing.assert_array_equal(X[0, 0], MODEL.q_neutral)


def test_rems_command_clips_and_refuses_non_finite():
    vmax = np.asarray(MODEL.velocity_limits, dtype=np.float64)
    u = np.zeros(5)
    dq = np.array([10.0, -10.0, 0.001, -0.0, 0.5]) * vmax
    assert rems_command(dq, vmax, u, False)
    np.testing.assert_array_equal(u, np.clip(dq, -vmax, vmax))
    assert rems_command(dq, vmax, u, True)
    np.testing.assert_array_equal(u, 0.0)
    before = u.copy()
    bad = dq.copy()
    bad[3] = math.nan
    assert not rems_command(bad, vmax, u, False)
    np.testing.assert_array_equal(u, before)


def test_read_state_noise_is_the_generator_stream_in_order():
    """Block draws give exactly the values of one draw of q noise then dq noise per reading."""
    r = SimulatedREMS(MODEL, seed=42, encoder_noise=1e-5, velocity_noise=1e-4)
    ref = np.random.default_rng(42)
    for k in range(3000):  # more than one block of draws
        if k % 7 == 0:
            r.advance(1e-3)
        s = r.read_state()
        true = r.true_state
        np.testing.assert_array_equal(s.q, true.q + 1e-5 * ref.standard_normal(5))
        np.testing.assert_array_equal(s.dq, true.dq + 1e-4 * ref.standard_normal(5))
        assert not s.q.flags.writeable and not s.dq.flags.writeable
    r.velocity_noise = 0.0  # changed on the fly: the leftover draws are used first
    for _ in range(10):
        s = r.read_state()
        np.testing.assert_array_equal(s.q, r.true_state.q + 1e-5 * ref.standard_normal(5))
        np.testing.assert_array_equal(s.dq, r.true_state.dq)


def test_states_are_read_only_snapshots_that_never_change():
    """True states and readings stay as handed out, across the blocks of the state rings."""
    r = SimulatedREMS(MODEL, seed=0, command_timeout_s=math.inf)
    r.command_velocity(0.05 * np.asarray(MODEL.velocity_limits), 0.0)
    kept = []
    for k in range(700):  # more than two blocks of rows
        r.advance(1e-3)
        a = r.true_state
        assert r.true_state is a  # one object per step
        s = r.read_state()
        assert not (a.q.flags.writeable or a.dq.flags.writeable or s.q.flags.writeable or s.dq.flags.writeable)
        if k % 50 == 0:
            kept.append((a, a.q.copy(), a.dq.copy(), s, s.q.copy(), s.dq.copy()))
    for a, q, dq, s, sq, sdq in kept:
        np.testing.assert_array_equal(a.q, q)
        np.testing.assert_array_equal(a.dq, dq)
        np.testing.assert_array_equal(s.q, sq)
        np.testing.assert_array_equal(s.dq, sdq)
    assert len({float(a.q[3]) for a, *_ in kept}) == len(kept)  # the robot moved


# -- simulated sensors -----------------------------------------------------------------------------


def reference_sensor_stream(seed, truths, *, noise, drift, res, sat, bias_std, drop_rate, period):
    """The measurement model of forcectl.hal.sim_sensors, vectorised, one draw at a time."""
    rng = np.random.default_rng(seed)
    bias = rng.standard_normal(6) * bias_std
    out, t_prev = [], 0.0
    for k, truth in enumerate(truths):
        tk = k * period
        dt = tk - t_prev
        t_prev = tk
        if dt > 0 and np.any(drift > 0):
            bias = bias + drift * math.sqrt(dt) * rng.standard_normal(6)
        w = truth + bias + noise * rng.standard_normal(6)
        lost = drop_rate > 0 and rng.random() < drop_rate
        w = np.clip(w, -sat, sat)
        w = np.where(res > 0, np.round(w / np.where(res > 0, res, 1.0)) * res, w)
        out.append(None if lost else w)
    return out


@pytest.mark.parametrize("drop_rate", [0.0, 0.2])
def test_sensor_measurements_match_the_vectorised_model(drop_rate):
    rng = np.random.default_rng(5)
    n = 1500  # several blocks of draws
    truths = rng.standard_normal((n, 6)) * np.r_[20.0, 20.0, 60.0, 1.0, 1.0, 1.0]
    kw = {
        "noise": np.r_[0.02, 0.02, 0.02, 5e-4, 5e-4, 5e-4],
        "drift": np.r_[2e-3, 2e-3, 2e-3, 5e-5, 5e-5, 5e-5],
        "res": np.r_[0.01, 0.01, 0.0, 2.5e-4, 2.5e-4, 2.5e-4],
    }
    rng_range = np.r_[40.0, 40.0, 120.0, 2.0, 2.0, 2.0]
    sensor = SimulatedForceSensor(
        "wrist",
        "wrist_sensor",
        calibrated_range=rng_range,
        noise_std=kw["noise"],
        resolution=kw["res"],
        bias_drift=kw["drift"],
        bias_std=0.3,
        drop_rate=drop_rate,
        seed=9,
    )
    ref = reference_sensor_stream(
        9, truths, sat=1.05 * rng_range, bias_std=0.3, drop_rate=drop_rate, period=1 / 200, **kw
    )
    got = {}
    for k in range(n):
        sensor.set_truth(k / 200, truths[k])
        s = sensor.sample(k / 200 + 0.5e-3)
        if s is not None:
            got[s.seq] = s
    for k, w in enumerate(ref):
        if w is None:
            assert k not in got
        else:
            np.testing.assert_array_equal(got[k].wrench, w)


def test_sensor_tare_is_the_mean_of_the_last_raw_measurements():
    s = SimulatedWristSensor(seed=3, tare_samples=5, latency_s=0.0)
    raws = []
    for k in range(13):  # the history ring wraps around
        s.set_truth(k / 200, np.full(6, 0.1 * k))
        raws.append(s.latest().wrench)  # before a tare the output is the raw measurement
    s.tare()
    np.testing.assert_array_equal(s.tare_offset, np.mean(np.asarray(raws[-5:]), axis=0))
    s.set_truth(13 / 200, np.full(6, 1.3))
    assert s.is_tared and s.latest().seq == 13


# -- estimation ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_kalman_step_is_the_matrix_form(steps):
    k = SteadyStateKalman(1 / 200, np.r_[0.005, 0.02, 0.3], np.r_[50.0, 200.0, 25.0], 3)
    rng = np.random.default_rng(1)
    X = rng.standard_normal(6)
    z = rng.standard_normal(3)
    ref = k.transition(steps) @ X + k.B @ z
    got = X.copy()
    kalman_step(got, np.ascontiguousarray(k.K.ravel()), k.dt, z, steps)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-15)
    kalman_step(got, np.ascontiguousarray(k.K.ravel()), k.dt, z, -1)
    np.testing.assert_array_equal(got, np.r_[z, 0.0, 0.0, 0.0])


def test_estimator_measure_is_the_documented_inverse_model():
    est = ForceEstimator(MODEL)
    rng = np.random.default_rng(2)
    S = est.state.copy()
    bD, bW = rng.standard_normal(6), rng.standard_normal(6)
    S["drill_bias"][0], S["wrist_bias"][0] = bD, bW
    mg = est.tool.mass * est.tool.gravity
    M, c_T = S["M"][0], S["com_tip_m"][0]
    np.testing.assert_array_equal(S["tool_weight_N"][0], mg)
    for _ in range(50):
        q = MODEL.q_lower + (MODEL.q_upper - MODEL.q_lower) * rng.random(5)
        R_T = np.asarray(MODEL.tool_pose(q)[1])
        D, W = rng.standard_normal(6), rng.standard_normal(6)
        estimator_measure(S, R_T, D, W, True, True)
        F_T = R_T @ (D - bD)[:3]
        v = M @ (W - bW)
        F_H = np.r_[R_T @ v[:3] - mg - F_T, R_T @ v[3:] - np.cross(R_T @ c_T, mg)]
        np.testing.assert_allclose(S["F_T_raw_N"][0], F_T, rtol=0, atol=1e-14)
        np.testing.assert_allclose(S["F_H_raw"][0], F_H, rtol=0, atol=1e-13)


def test_estimator_state_is_a_named_record_owned_by_the_estimator():
    """No views into a packed buffer: a copy owns its record, and the record's fields are the documented ones."""
    import copy
    import pickle

    from forcectl.hal.estimation import ESTIMATOR_STATE

    est = ForceEstimator(MODEL)
    assert est.state.dtype == ESTIMATOR_STATE and est.state.shape == (1,)
    assert set(ESTIMATOR_STATE.names) >= {"drill_bias", "wrist_bias", "M", "tool_weight_N", "com_tip_m", "period_s"}
    np.testing.assert_array_equal(est.state["gain_T"][0], est.filters[0].gains)
    for clone in (copy.deepcopy(est), pickle.loads(pickle.dumps(est))):
        assert not np.shares_memory(clone.state, est.state)
        np.testing.assert_array_equal(clone.state, est.state)


def test_estimator_output_is_the_filtered_and_extrapolated_model():
    """A whole update against the filters stepped with the matrix form."""
    wm = WrenchModel(MODEL)
    est = ForceEstimator(MODEL)
    q = MODEL.q_neutral.copy()
    w0 = wm.wrist(q, np.zeros(6), np.zeros(3))
    est.tare(q, WrenchSample("wrist", 0, 0, w0, "wrist_sensor"), WrenchSample("drill", 0, 0, np.zeros(6), "tool_tip"))
    fT = SteadyStateKalman(1 / 200, 0.005, 50.0, 3)
    R_T = np.asarray(MODEL.tool_pose(q)[1])
    rng = np.random.default_rng(4)
    for k in range(1, 60):
        F_T = rng.standard_normal(3)
        d = WrenchSample("drill", k / 200, k, np.r_[R_T.T @ F_T, 0, 0, 0], "tool_tip")
        e = est.update(k / 200 + 0.002, q, None, d)
        if k == 1:
            fT.reset(F_T)
        else:
            fT.X = fT.transition(1) @ fT.X + fT.B @ F_T
        np.testing.assert_allclose(e.F_T, fT.X[:3] + 0.002 * fT.X[3:], rtol=0, atol=1e-12)


# -- wrench model -----------------------------------------------------------------------------------------


def test_sensor_truth_against_the_transport_form():
    wm = WrenchModel(MODEL)
    mg = wm.tool.mass * wm.tool.gravity
    com = np.asarray(wm.tool.com, dtype=np.float64)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = MODEL.q_lower + (MODEL.q_upper - MODEL.q_lower) * rng.random(5)
        p_S, R_S = (np.asarray(a) for a in MODEL.frame_pose(q, wm.sensor_frame))
        p_T, R_T = (np.asarray(a) for a in MODEL.tool_pose(q))
        F_H, F_T = rng.standard_normal(6), rng.standard_normal(3)
        W, D = np.empty(6), np.empty(6)
        sensor_truth(p_S, R_S, p_T, R_T, F_H, F_T, mg, com, W, D)
        # the docstring's form: transport to the sensor origin, rotate to its axes, add the tool weight
        w = transport_wrench(F_H, p_T - p_S) + np.r_[F_T, np.cross(p_T - p_S, F_T)]
        g = R_S.T @ mg
        ref = rotate_wrench(w, R_S.T) + np.r_[g, np.cross(com, g)]
        np.testing.assert_allclose(W, ref, rtol=0, atol=1e-13)
        np.testing.assert_allclose(D, np.r_[R_T.T @ F_T, 0, 0, 0], rtol=0, atol=1e-15)
        W2 = np.empty(6)
        wrist_truth_into(p_S, R_S, p_T, F_H, F_T, mg, com, W2)
        np.testing.assert_array_equal(W2, W)
        np.testing.assert_array_equal(wm.wrist_at(p_S, R_S, p_T, F_H, F_T), W)


# -- interpreted and compiled runs agree ----------------------------------------------------------------------

_SCENARIO = r"""
import json, math, numpy as np
from forcectl.admittance import RobotModel
from forcectl.errors import ConfigError, InputError
from forcectl.hal import SimulatedREMS, SimulatedWristSensor, SimulatedDrillSensor, Fault
from forcectl.hal.wrench import WrenchModel
from forcectl.hal.estimation import ForceEstimator
from forcectl.sim.plan import DrillingPlan, PlanRegion
from forcectl.sim.surgeons import SimulatedSurgeon, surgeon_profile
m = RobotModel.rems()
wm = WrenchModel(m)
wps = np.array([[0.0, 0.0, -0.004], [0.002, 0.0, -0.004], [0.0, 0.002, -0.005]])
plan = DrillingPlan((PlanRegion("cortical_bone", False, np.zeros(3), wps, 2, 0.004),
                     PlanRegion("tegmen", True, np.r_[0.003, 0, 0], wps + 0.001, 1, 0.004)), np.r_[0.0, 0.0, 1.0])
hand = SimulatedSurgeon(surgeon_profile("erratic"), plan, np.random.default_rng(1), region_time=0.2)
robot = SimulatedREMS(m, seed=2)
wrist = SimulatedWristSensor(seed=3, faults=[Fault("spike", 0.2, 0.0, 1, 3.0), Fault("stuck", 0.3, 0.02)])
drill = SimulatedDrillSensor(seed=4, drop_rate=0.1)
est = ForceEstimator(m)
out = []
W, D = np.empty(6), np.empty(6)
p_prev = np.zeros(3)
for k in range(1, 800):
    t = k * 1e-3
    robot.advance(1e-3)
    q = robot.true_state.q
    p_T, R_T = m.tool_pose(q)
    p_S, R_S = m.frame_pose(q, wm.sensor_frame)
    p = np.asarray(p_T) - np.asarray(m.tool_pose(m.q_neutral)[0])
    F_H = hand.hand_wrench(t, p, (p - p_prev) * 1e3, 0.4 + 0.3 * math.sin(9 * t))
    p_prev = p
    F_T = np.array([0.1, 0.0, 0.4 + 0.3 * math.sin(9 * t)])
    if k % 5 == 0:
        W, D = wm.truth(q, F_H, F_T)
        wrist.set_truth(t, W)
        drill.set_truth(t, D)
    if k == 100:
        est.tare(q, wrist.latest(), drill.latest())
    if k % 2 == 0:
        js = robot.read_state()
        ws, ds = wrist.sample(t), drill.sample(t)
        row = list(F_H) + list(js.q) + list(js.dq)
        if k > 100:
            e = est.update(t, js.q, ws, ds)
            row += list(e.F_H) + list(e.F_T)
        out.append([float(x) for x in row])
        robot.command_velocity(0.01 * np.r_[F_H[:3], 0.1, -0.1], t)
print(json.dumps(out))
"""


def test_interpreted_kernels_give_the_compiled_results():
    def run(disable):
        env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable else "0")
        proc = subprocess.run([sys.executable, "-c", _SCENARIO], capture_output=True, text=True, env=env, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout)

    compiled, interpreted = run(False), run(True)
    assert len(compiled) == len(interpreted)
    for a, b in zip(compiled, interpreted, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_sensor_parameters_assigned_later_reach_the_kernel():
    s = SimulatedForceSensor("wrist", "wrist_sensor", calibrated_range=10.0, noise_std=0.5, seed=0)
    s.noise_std = 0.0
    s.resolution = 0.25
    s.set_truth(0.0, np.full(6, 1.1))
    np.testing.assert_array_equal(s.latest().wrench, np.full(6, 1.0))  # no noise, quantised to 0.25
    s.saturation_fraction = 0.1  # saturates at 1.0
    s.set_truth(1 / 200, np.full(6, 1.1))
    assert s.latest().status and s.is_saturated
    np.testing.assert_array_equal(s.latest().wrench, np.full(6, 1.0))
    with pytest.raises(ConfigError, match="noise_std"):
        s.noise_std = -1.0


# -- fused entry points with the compiled kinematics -----------------------------------------------------------


class _PinocchioOnly:
    """The model without its compiled kinematics (kernel_tables), as a non-compiled model."""

    def __init__(self, model):
        self._m = model

    def __getattr__(self, name):
        if name == "kernel_tables":
            raise AttributeError(name)
        return getattr(self._m, name)


@pytest.mark.parametrize("compiled", [True, False])
def test_advance_with_pose_is_advance_then_tool_pose(compiled):
    model = MODEL if compiled else _PinocchioOnly(MODEL)
    a, b = SimulatedREMS(model, seed=1), SimulatedREMS(MODEL, seed=1)
    for r in (a, b):
        r.command_velocity(0.3 * np.asarray(MODEL.velocity_limits), 0.0)
    p, R = np.empty(3), np.empty((3, 3))
    for _ in range(600):  # across blocks of the state ring, into the joint limits
        q = a.advance_with_pose(1e-3, p, R)
        b.advance(1e-3)
        p_ref, R_ref = MODEL.tool_pose(b.true_state.q)
        np.testing.assert_array_equal(q, b.true_state.q)
        np.testing.assert_array_equal(p, p_ref)
        np.testing.assert_array_equal(R, R_ref)
        assert np.array_equal(q, a.true_state.q) and not q.flags.writeable
        assert np.array_equal(a.true_q, q) and not a.true_q.flags.writeable
    with pytest.raises(InputError, match="dt"):
        a.advance_with_pose(0.0, p, R)


@pytest.mark.parametrize("compiled", [True, False])
def test_truth_is_the_kernel_truth_at_the_sensor_pose(compiled):
    wm = WrenchModel(MODEL if compiled else _PinocchioOnly(MODEL))
    mg = np.asarray(wm.tool.mass * wm.tool.gravity, dtype=np.float64)
    com = np.ascontiguousarray(wm.tool.com, dtype=np.float64)
    rng = np.random.default_rng(8)
    W, D = np.empty(6), np.empty(6)
    for _ in range(50):
        q = MODEL.q_lower + (MODEL.q_upper - MODEL.q_lower) * rng.random(5)
        p_T, R_T = MODEL.tool_pose(q)
        p_S, R_S = MODEL.frame_pose(q, wm.sensor_frame)
        F_H, F_T = rng.standard_normal(6), rng.standard_normal(3)
        sensor_truth(p_S, R_S, p_T, R_T, F_H, F_T, mg, com, W, D)
        W2, D2 = wm.truth(q, F_H, F_T)
        np.testing.assert_array_equal(W2, W)
        np.testing.assert_array_equal(D2, D)
        np.testing.assert_allclose(W2, wm.wrist(q, F_H, F_T), rtol=0, atol=1e-12)
        np.testing.assert_allclose(D2, wm.drill(q, F_T), rtol=0, atol=1e-15)
    q[2] = math.nan
    with pytest.raises(InputError, match="q"):
        wm.truth(q, F_H, F_T)
    with pytest.raises(InputError, match="F_H"):
        wm.truth(MODEL.q_neutral, F_H[:5], F_T)
    with pytest.raises(InputError, match="F_T"):
        wm.truth(MODEL.q_neutral, F_H, [0.0, math.inf, 0.0])


def test_estimator_with_compiled_tool_rotation_equals_the_given_rotation():
    wm = WrenchModel(MODEL)
    q0 = MODEL.q_neutral.copy()
    w0 = wm.wrist(q0, np.zeros(6), np.zeros(3))
    ests = [ForceEstimator(MODEL), ForceEstimator(MODEL)]
    for e in ests:
        e.tare(
            q0, WrenchSample("wrist", 0, 0, w0, "wrist_sensor"), WrenchSample("drill", 0, 0, np.zeros(6), "tool_tip")
        )
    rng = np.random.default_rng(6)
    for k in range(1, 40):
        q = MODEL.q_lower + (MODEL.q_upper - MODEL.q_lower) * rng.random(5)
        w = WrenchSample("wrist", k / 200, k, w0 + rng.standard_normal(6), "wrist_sensor")
        d = WrenchSample("drill", k / 200, k, rng.standard_normal(6), "tool_tip")
        a = ests[0].update(k / 200, q, w, d)
        b = ests[1].update(k / 200, q, w, d, R_T=MODEL.tool_pose(q)[1])
        np.testing.assert_array_equal(a.F_H, b.F_H)
        np.testing.assert_array_equal(a.F_T, b.F_T)
    q[0] = math.inf
    with pytest.raises(InputError, match="q"):
        ests[0].update(1.0, q, None, None)
