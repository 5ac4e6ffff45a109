import math

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import ConfigError, InputError, SensorFault
from forcectl.hal import SimulatedDrillSensor, SimulatedWristSensor, WrenchSample
from forcectl.hal.base import STATUS_GAUGE_ERROR
from forcectl.hal.estimation import ForceEstimator
from forcectl.hal.filters import LowPass, SteadyStateKalman, kalman_design, white_noise_q
from forcectl.hal.wrench import ToolLoad, WrenchModel

MODEL = RobotModel.rems()
T = 1 / 200


def random_q(rng):
    lo, hi = MODEL.q_lower, MODEL.q_upper
    return lo + (hi - lo) * rng.random(MODEL.nq)


def sample(name, t, seq, w, status=0):
    frame = "wrist_sensor" if name == "wrist" else "tool_tip"
    return WrenchSample(name, t, seq, w, frame, status)


@pytest.fixture
def wm():
    return WrenchModel(MODEL, ToolLoad(0.4, np.array([0.003, -0.002, -0.05])))


def tared(wm, q0, bias_W=None, bias_D=None, **kw):
    bias_W = np.zeros(6) if bias_W is None else bias_W
    bias_D = np.zeros(6) if bias_D is None else bias_D
    est = ForceEstimator(MODEL, tool_mass=wm.tool.mass, tool_com=wm.tool.com, **kw)
    w = wm.wrist(q0, np.zeros(6), np.zeros(3)) + bias_W
    est.tare(q0, sample("wrist", 0.0, 0, w), sample("drill", 0.0, 0, bias_D), dq=np.zeros(5))
    return est


def test_wrench_transport_is_consistent_with_work():
    rng = np.random.default_rng(0)
    from forcectl.hal.wrench import transport_wrench

    for _ in range(20):
        w = rng.standard_normal(6)
        a, b, v_b, omega = rng.standard_normal((4, 3))
        # power of a wrench on a rigid-body twist is independent of the reference point
        v_a = v_b + np.cross(omega, a - b)
        w_b = transport_wrench(w, a - b)
        assert w[:3] @ v_a + w[3:] @ omega == pytest.approx(w_b[:3] @ v_b + w_b[3:] @ omega)


def test_noise_free_estimates_equal_truth_across_orientations(wm):
    rng = np.random.default_rng(1)
    bW = rng.standard_normal(6) * 0.3
    bD = rng.standard_normal(6) * 0.05
    q0 = random_q(rng)
    est = tared(wm, q0, bW, bD, filter="none")
    for k in range(30):
        q = random_q(rng)
        F_H = rng.standard_normal(6) * np.r_[3, 3, 3, 0.1, 0.1, 0.1]
        F_T = rng.standard_normal(3)
        w = wm.wrist(q, F_H, F_T) + bW
        d = wm.drill(q, F_T) + bD
        e = est.update(
            0.005 * (k + 1), q, sample("wrist", 0.005 * (k + 1), k + 1, w), sample("drill", 0.005 * (k + 1), k + 1, d)
        )
        np.testing.assert_allclose(e.F_T, F_T, atol=1e-12)
        np.testing.assert_allclose(e.F_H, F_H, atol=1e-11)


def test_gravity_compensation_holds_as_the_tool_rotates(wm):
    rng = np.random.default_rng(2)
    est = tared(wm, MODEL.q_neutral, filter="none")
    worst = 0.0
    for k in range(50):
        q = random_q(rng)
        w = wm.wrist(q, np.zeros(6), np.zeros(3))
        e = est.update(k * T, q, sample("wrist", k * T, k + 1, w), sample("drill", k * T, k + 1, np.zeros(6)))
        worst = max(worst, float(np.abs(e.F_H).max()))
        # the raw reading really changes with orientation (the test is not vacuous)
    assert worst < 1e-12
    tilted = MODEL.q_neutral.copy()
    tilted[3:] = [0.5, -0.5]
    raw_change = wm.wrist(tilted, np.zeros(6), np.zeros(3)) - wm.wrist(MODEL.q_neutral, np.zeros(6), np.zeros(3))
    assert np.abs(raw_change).max() > 0.5


def test_tissue_reaction_removed_from_wrist(wm):
    q = MODEL.q_neutral
    est = tared(wm, q, filter="none")
    F_T = np.array([0.2, -0.1, 1.5])
    F_H = -np.r_[F_T, 0, 0, 0]  # hand balances tissue: wrist reads only gravity
    w = wm.wrist(q, F_H, F_T)
    np.testing.assert_allclose(w, wm.wrist(q, np.zeros(6), np.zeros(3)), atol=1e-12)
    e = est.update(T, q, sample("wrist", T, 1, w), sample("drill", T, 1, wm.drill(q, F_T)))
    np.testing.assert_allclose(e.F_H, F_H, atol=1e-12)


@pytest.mark.parametrize("dt", [T, 0.001, 1.0 / 7.0, np.float64(0.005), 2.5])
@pytest.mark.parametrize("var", [200.0**2, 1.0, 3.3e-5])
def test_white_noise_q_is_filterpys_to_the_last_bit(dt, var):
    from filterpy.common import Q_discrete_white_noise

    ref = np.asarray(Q_discrete_white_noise(dim=2, dt=dt, var=var), dtype=np.float64)
    q = white_noise_q(dt, var)
    assert q.dtype == np.float64 and q.shape == (2, 2)
    assert q.tobytes() == ref.tobytes()


def test_importing_the_simulator_loads_neither_filterpy_nor_scipy_stats():
    import subprocess
    import sys

    code = (
        "import sys, forcectl.sim\n"
        "from forcectl.hal.estimation import ForceEstimator\n"
        "from forcectl.hal.filters import SteadyStateKalman\n"
        "SteadyStateKalman(0.005, 0.02, 200.0, 3)\n"
        "print(sorted(m for m in ('filterpy', 'scipy.stats') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_filterpy_converges_to_the_steady_state_gain():
    from filterpy.kalman import KalmanFilter

    F, Q, K, P = kalman_design(T, 0.02, 200.0)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R = F, np.array([[1.0, 0.0]]), Q, np.array([[0.02**2]])
    kf.P *= 10.0
    for _ in range(3000):
        kf.predict()
        kf.update(np.array([0.0]))
    np.testing.assert_allclose(kf.K.ravel(), K, rtol=1e-8)


def test_kalman_noise_free_constant_and_ramp_have_no_lag():
    k = SteadyStateKalman(T, 0.01, 100.0, 2)
    c = np.array([1.0, -2.0])
    for i in range(400):
        k.update(c + np.array([0.0, 3.0]) * i * T)  # axis 1: ramp 3 /s
    np.testing.assert_allclose(k.value, c + np.array([0.0, 3.0]) * 399 * T, atol=1e-9)
    np.testing.assert_allclose(k.rate, [0.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(k.extrapolate(0.002), c + np.array([0.0, 3.0]) * (399 * T + 0.002), atol=1e-9)


def test_lowpass_ramp_lag_matches_analytic():
    lp = LowPass(T, 20.0, 1)
    assert lp.alpha == pytest.approx(1 - math.exp(-2 * math.pi * 20 * T))
    slope = 2.0
    for i in range(2000):
        lp.update(np.array([slope * i * T]))
    lag = (slope * 1999 * T - lp.value[0]) / slope
    assert lag == pytest.approx(lp.ramp_lag_s, rel=1e-9)
    assert lp.ramp_lag_s == pytest.approx(T * (1 - lp.alpha) / lp.alpha)


@pytest.mark.parametrize("filt", [SteadyStateKalman(T, 0.02, 200.0, 1), LowPass(T, 20.0, 1)], ids=["kalman", "lowpass"])
@pytest.mark.parametrize("f_hz", [2.0, 10.0, 30.0])
def test_frequency_response_matches_simulated_sinusoid(filt, f_hz):
    filt.reset()
    n = 4000
    k = np.arange(n)
    z = np.sin(2 * math.pi * f_hz * k * T)
    out = np.empty(n)
    for i in range(n):
        filt.update(np.array([z[i]]))
        out[i] = filt.value[0]
    H = filt.frequency_response(f_hz)[0]
    expected = np.imag(H * np.exp(2j * math.pi * f_hz * k * T))
    np.testing.assert_allclose(out[2000:], expected[2000:], atol=1e-9)


def test_default_filter_bandwidth_and_lag_are_reasonable():
    est = ForceEstimator(MODEL)
    fT, fH = est.filters
    f = np.linspace(0.5, 99, 4000)
    for filt in (fT, fH):
        mag = np.abs(filt.frequency_response(f))
        bw = f[np.argmax(mag < 1 / math.sqrt(2))]
        assert 20.0 < bw < 40.0
        phase_delay_10hz = -np.angle(filt.frequency_response(10.0)[0]) / (2 * math.pi * 10.0)
        assert 0 < phase_delay_10hz < 0.005


def test_noisy_rms_error_below_documented_bound(wm):
    """Drill noise 5 mN/axis: RMS |F_T error| <= 7 mN (documented), below the raw 8.7 mN."""
    drill = SimulatedDrillSensor(seed=3, bias=np.zeros(6), bias_drift=0.0, latency_s=0.0)
    q = MODEL.q_neutral
    F_T = np.array([0.3, -0.2, 1.0])
    est = ForceEstimator(MODEL, tool_mass=wm.tool.mass, tool_com=wm.tool.com)
    tare_samples = []
    for i in range(500):  # 0.5 s unloaded: the tare averages 100 samples
        s = drill.set_truth(i * 1e-3, np.zeros(6))
        if not tare_samples or tare_samples[-1] is not s:
            tare_samples.append(s)
    w0 = sample("wrist", 0.0, 0, wm.wrist(q, np.zeros(6), np.zeros(3)))
    est.tare(q, w0, tare_samples)
    errs, raw = [], []
    for i in range(500, 10501):
        t = i * 1e-3
        d = drill.set_truth(t, wm.drill(q, F_T))
        if i % 2 == 0:
            e = est.update(t, q, None, d)
            if t > 0.2:
                errs.append(e.F_T - F_T)
                raw.append(d.wrench[:3] - F_T)
    rms = math.sqrt(np.mean(np.sum(np.square(errs), axis=1)))
    rms_raw = math.sqrt(np.mean(np.sum(np.square(raw), axis=1)))
    bound = math.sqrt(np.sum(est.filters[0].posterior_std() ** 2))
    assert rms < 7e-3
    assert rms < 0.85 * rms_raw
    assert rms == pytest.approx(bound, rel=0.35)  # near the theory (500 Hz calls extrapolate)


def test_refuses_without_tare_and_tare_checks(wm):
    est = ForceEstimator(MODEL)
    q = MODEL.q_neutral
    w = sample("wrist", 0.0, 0, wm.wrist(q, np.zeros(6), np.zeros(3)))
    d = sample("drill", 0.0, 0, np.zeros(6))
    with pytest.raises(SensorFault, match="tare"):
        est.update(0.0, q, w, d)
    with pytest.raises(SensorFault, match="still"):
        est.tare(q, w, d, dq=np.full(5, 0.01))
    with pytest.raises(SensorFault, match="flagged") as info:
        est.tare(q, w, sample("drill", 0.0, 0, np.zeros(6), STATUS_GAUGE_ERROR))
    assert info.value.signal == "drill" and info.value.status == STATUS_GAUGE_ERROR
    w2 = sample("wrist", 0.005, 1, wm.wrist(q, np.r_[1.0, 0, 0, 0, 0, 0], np.zeros(3)))
    with pytest.raises(SensorFault, match="steady"):
        est.tare(q, [w, w2], d)
    with pytest.raises(SensorFault, match="non-finite"):
        est.tare(q, w, sample("drill", 0.0, 0, [math.nan, 0, 0, 0, 0, 0]))
    assert not est.is_tared
    est.tare(q, [w, w], [d, d])
    assert est.is_tared
    with pytest.raises(InputError, match="q"):
        est.update(0.0, [0.0, math.nan, 0, 0, 0], w, d)
    with pytest.raises(InputError, match=r"drill\.frame"):
        est.update(0.01, q, w, sample("wrist", 0.01, 5, np.zeros(6)))  # a wrist sample passed as drill
    with pytest.raises(ConfigError, match="filter"):
        ForceEstimator(MODEL, filter="median")  # type: ignore[arg-type]


def test_ages_sequences_and_invalid_samples(wm):
    q = MODEL.q_neutral
    est = tared(wm, q)
    e = est.update(0.0, q, None, None)
    assert e.wrist_seq is None and e.drill_seq is None and e.wrist_age_s == math.inf
    np.testing.assert_array_equal(e.F_T, 0.0)
    w = wm.wrist(q, np.zeros(6), np.zeros(3))
    e = est.update(0.006, q, sample("wrist", 0.005, 7, w), sample("drill", 0.005, 3, np.zeros(6)))
    assert (e.wrist_seq, e.drill_seq) == (7, 3)
    assert e.wrist_age_s == pytest.approx(0.001) and e.drill_age_s == pytest.approx(0.001)
    # a repeated sequence number is not fresh: the age grows
    e = est.update(0.012, q, sample("wrist", 0.010, 7, w), sample("drill", 0.010, 4, np.zeros(6)))
    assert e.wrist_seq == 7 and e.wrist_age_s == pytest.approx(0.007) and e.drill_age_s == pytest.approx(0.002)
    # a flagged sample is reported in the status but not used
    e = est.update(0.016, q, sample("wrist", 0.015, 8, w, STATUS_GAUGE_ERROR), None)
    assert e.wrist_status == STATUS_GAUGE_ERROR and e.wrist_seq == 7
    e = est.update(0.021, q, sample("wrist", 0.020, 9, w * math.nan), None)
    assert e.wrist_seq == 7 and e.wrist_status == 0 and np.all(np.isfinite(e.F_H))
    assert est.n_rejected == {"wrist": 2, "drill": 0}
    e = est.update(0.031, q, sample("wrist", 0.030, 11, w), None)
    assert e.wrist_seq == 11 and est.n_lost["wrist"] == 3


def test_closed_loop_with_simulated_sensors_tracks_truth_between_samples(wm):
    """200 Hz sensors, 500 Hz estimator, ramping tissue force: Kalman extrapolation keeps up."""
    wrist = SimulatedWristSensor(seed=1, noise_std=0.0, resolution=0.0, bias_drift=0.0, latency_s=0.0)
    drill = SimulatedDrillSensor(seed=2, noise_std=0.0, resolution=0.0, bias_drift=0.0, latency_s=0.0)
    q = MODEL.q_neutral.copy()
    q[3] = 0.3
    est = ForceEstimator(MODEL, tool_mass=wm.tool.mass, tool_com=wm.tool.com)
    wrist.set_truth(0.0, wm.wrist(q, np.zeros(6), np.zeros(3)))
    drill.set_truth(0.0, np.zeros(6))
    est.tare(q, wrist.latest(), drill.latest())
    F_H = np.array([0.5, 0.2, -1.0, 0.01, 0.0, 0.0])
    for i in range(1, 1001):
        t = i * 1e-3
        F_T = np.array([0.0, 0.0, 2.0 * t])  # 2 N/s ramp
        wrist.set_truth(t, wm.wrist(q, F_H, F_T))
        drill.set_truth(t, wm.drill(q, F_T))
        if i % 2 == 0:
            e = est.update(t, q, wrist.latest(), drill.latest())
    np.testing.assert_allclose(e.F_T, [0.0, 0.0, 2.0], atol=1e-8)
    np.testing.assert_allclose(e.F_H, F_H, atol=1e-8)
    assert e.drill_age_s <= 0.005 + 1e-12


def test_noisy_hand_wrench_rms_below_documented_bound(wm):
    """Default wrist (20 mN) and drill (5 mN) noise: RMS |F_H force error| <= 30 mN (raw about 36 mN)."""
    kw = dict(bias=np.zeros(6), bias_drift=0.0, latency_s=0.0)
    wrist = SimulatedWristSensor(seed=8, **kw)
    drill = SimulatedDrillSensor(seed=9, **kw)
    q = MODEL.q_neutral.copy()
    q[3:] = [0.2, -0.1]
    est = ForceEstimator(MODEL, tool_mass=wm.tool.mass, tool_com=wm.tool.com)
    ws, ds = [], []
    for i in range(500):
        t = i * 1e-3
        w = wrist.set_truth(t, wm.wrist(q, np.zeros(6), np.zeros(3)))
        d = drill.set_truth(t, wm.drill(q, np.zeros(3)))
        if w is not None and (not ws or ws[-1] is not w):
            ws.append(w)
        if d is not None and (not ds or ds[-1] is not d):
            ds.append(d)
    est.tare(q, ws, ds)
    F_H = np.array([1.0, -0.5, -2.0, 0.02, 0.0, -0.01])
    F_T = np.array([0.1, 0.0, 1.2])
    errs = []
    for i in range(500, 10501):
        t = i * 1e-3
        wrist.set_truth(t, wm.wrist(q, F_H, F_T))
        drill.set_truth(t, wm.drill(q, F_T))
        if i % 2 == 0:
            e = est.update(t, q, wrist.latest(), drill.latest())
            if t > 0.7:
                errs.append(e.F_H - F_H)
    errs = np.asarray(errs)
    rms_f = math.sqrt(np.mean(np.sum(errs[:, :3] ** 2, axis=1)))
    rms_tau = math.sqrt(np.mean(np.sum(errs[:, 3:] ** 2, axis=1)))
    assert rms_f < 30e-3
    assert rms_tau < 4e-3
    np.testing.assert_allclose(errs.mean(axis=0), 0.0, atol=3e-3)  # unbiased after the tare


@pytest.mark.parametrize("filt", ["kalman", "lowpass"])
def test_given_tool_rotation_is_checked(wm, filt):
    """A caller's R_T goes into the kernels: (3, 3) and finite, else InputError naming R_T, state untouched."""
    q0 = MODEL.q_neutral.copy()
    est, ref = tared(wm, q0, filter=filt), tared(wm, q0, filter=filt)
    R = MODEL.tool_pose(q0)[1]
    rng = np.random.default_rng(2)
    bad = [np.eye(2), np.eye(3)[:2], np.ones(3), np.full((3, 3), np.nan), [[1.0, 0, 0], [0, np.inf, 0], [0, 0, 1]]]
    for k in range(1, 30):
        w = sample("wrist", k * T, k, rng.standard_normal(6))
        d = sample("drill", k * T, k, rng.standard_normal(6))
        with pytest.raises(InputError, match="R_T") as err:
            est.update(k * T, q0, w, d, R_T=bad[k % len(bad)])
        assert err.value.signal == "R_T"
        a = est.update(k * T, q0, w, d, R_T=R.tolist() if k % 2 else R)  # a nested list is converted
        b = ref.update(k * T, q0, w, d)
        np.testing.assert_array_equal(a.F_H, b.F_H)
        np.testing.assert_array_equal(a.F_T, b.F_T)
        assert np.all(np.isfinite(a.F_H)) and np.all(np.isfinite(a.F_T))


def _estimates_equal(a, b):
    np.testing.assert_allclose(a.F_T, b.F_T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.F_H, b.F_H, rtol=0, atol=1e-12)
    assert (a.t, a.wrist_age_s, a.drill_age_s) == (b.t, b.wrist_age_s, b.drill_age_s)
    assert (a.wrist_seq, a.drill_seq, a.wrist_status, a.drill_status) == (
        b.wrist_seq,
        b.drill_seq,
        b.wrist_status,
        b.drill_status,
    )


def test_one_kernel_update_equals_the_general_path(wm):
    """Without R_T the Kalman update is one estimator_tick call: the same estimates and bookkeeping as with R_T.

    The sample stream has everything the bookkeeping handles: repeats, lost samples,
    a flagged and a non-finite sample, a gap that restarts the filters and calls between samples.
    """
    rng = np.random.default_rng(7)
    q = random_q(rng)
    fast, general = tared(wm, q), tared(wm, q)
    assert fast._kin is not None  # the model is compiled: update() takes the kernel path
    R = np.asarray(MODEL.tool_pose(q)[1])
    seq, t_s = 0, 0.0
    w = d = None
    for i in range(1, 400):
        t = i * 0.002
        if i % 5 in (0, 3) and not 250 <= i < 300:  # new samples at 200 Hz; none for 0.1 s (> max_gap_s)
            seq += 1 if i % 97 else 4  # every 97th: three lost
            t_s = t - 0.001  # timestamps a millisecond old
            wrench_w = wm.wrist(q, rng.standard_normal(6), rng.standard_normal(3))
            status = STATUS_GAUGE_ERROR if i == 120 else 0
            if i == 140:
                wrench_w = wrench_w * math.nan
            w = sample("wrist", t_s, seq, wrench_w, status)
            d = sample("drill", t_s, seq, np.r_[rng.standard_normal(3), 0.0, 0.0, 0.0])
        _estimates_equal(fast.update(t, q, w, d), general.update(t, q, w, d, R_T=R))
    assert fast.n_lost == general.n_lost and fast.n_rejected == general.n_rejected
    assert fast.n_rejected["wrist"] == 2 and fast.n_lost["wrist"] > 0


def test_one_kernel_update_takes_nothing_from_a_refused_call(wm):
    """A non-finite q raises before any sample is taken: the next valid call uses them, as the general path does."""
    q = MODEL.q_neutral.copy()
    fast, general = tared(wm, q), tared(wm, q)
    R = np.asarray(MODEL.tool_pose(q)[1])
    w = sample("wrist", 0.005, 1, wm.wrist(q, np.r_[1.0, 0, 0, 0, 0, 0], np.zeros(3)))
    d = sample("drill", 0.005, 1, np.r_[0.2, 0.0, 0.1, 0.0, 0.0, 0.0])
    bad = q.copy()
    bad[2] = math.nan
    for est in (fast, general):
        with pytest.raises(InputError, match="q") as info:
            est.update(0.006, bad, w, d)
        assert info.value.element == 2
        with pytest.raises(InputError, match="q"):
            est.update(0.006, q[:3], w, d)
    assert fast.state["R_T"][0].tolist() == [[0.0] * 3] * 3  # the kernel changed nothing
    _estimates_equal(fast.update(0.006, q, w, d), general.update(0.006, q, w, d, R_T=R))
    np.testing.assert_allclose(fast.state["R_T"][0], R, rtol=0, atol=1e-15)
    # a wrist sample in the wrong frame: the new drill sample still counts, on both paths
    d2 = sample("drill", 0.010, 2, np.r_[0.4, 0.0, 0.1, 0.0, 0.0, 0.0])
    w2 = sample("drill", 0.010, 2, np.zeros(6))
    for est, kw in ((fast, {}), (general, {"R_T": R})):
        with pytest.raises(InputError, match=r"wrist\.frame"):
            est.update(0.011, q, w2, d2, **kw)
    _estimates_equal(fast.update(0.012, q, w, d2), general.update(0.012, q, w, d2, R_T=R))


def test_the_kalman_states_are_the_records_also_in_copies_and_pickles(wm):
    """The filters step on the record's X_T / X_H; a deep copy or a pickle keeps its own in its own record, and runs on alike."""
    import copy
    import pickle

    rng = np.random.default_rng(3)
    q = random_q(rng)
    est = tared(wm, q)
    fT, fH = est.filters
    assert np.shares_memory(fT.X, est.state) and np.shares_memory(fH.X, est.state)

    def feed(e, i0, n):
        out = []
        for i in range(i0, i0 + n):
            t = i * 0.005
            w = sample("wrist", t, i, wm.wrist(q, np.r_[0.5, 0.1, 0.0, 0.0, 0.0, 0.0] * i, np.zeros(3)))
            d = sample("drill", t, i, np.r_[0.01 * i, 0.0, 0.02, 0.0, 0.0, 0.0])
            out.append(e.update(t + 0.001, q, w, d))
        return out

    feed(est, 1, 20)
    copies = [copy.deepcopy(est), pickle.loads(pickle.dumps(est))]
    for c in copies:
        cT, cH = c.filters
        assert np.shares_memory(cT.X, c.state) and np.shares_memory(cH.X, c.state)
        assert not np.shares_memory(cT.X, est.state)
        np.testing.assert_array_equal(c.state["X_T"][0], est.state["X_T"][0])
    ref = feed(est, 21, 20)
    for c in copies:
        for a, b in zip(feed(c, 21, 20), ref, strict=True):
            _estimates_equal(a, b)
            assert a.F_H.tobytes() == b.F_H.tobytes() and a.F_T.tobytes() == b.F_T.tobytes()
    np.testing.assert_array_equal(fT.X, est.state["X_T"][0])
    assert np.any(fT.X != 0.0) and np.any(fH.X != 0.0)


def test_a_kalman_filter_keeps_its_state_in_a_record_field_and_refuses_a_wrong_one():
    """keep_state_in carries the values over, the filter's steps write the field, and a copy of record and filter stays shared."""
    import copy

    from forcectl.hal.filters import SteadyStateKalman

    f = SteadyStateKalman(0.005, 0.01, 5.0, 3)
    f.update(np.array([1.0, 2.0, 3.0]))
    f.update(np.array([1.5, 2.0, 2.5]))
    before = f.X.copy()
    rec = np.zeros(1, dtype=[("a", np.float64), ("X", np.float64, (6,))])
    f.keep_state_in(rec, "X")
    np.testing.assert_array_equal(rec["X"][0], before)
    f.update(np.array([2.0, 2.0, 2.0]))
    np.testing.assert_array_equal(rec["X"][0], f.X)
    assert not np.array_equal(rec["X"][0], before)
    f.X = np.arange(6.0)  # assignment writes the field in place
    np.testing.assert_array_equal(rec["X"][0], np.arange(6.0))
    rec2, f2 = copy.deepcopy((rec, f))
    f2.update(np.zeros(3))
    np.testing.assert_array_equal(rec2["X"][0], f2.X)
    np.testing.assert_array_equal(rec["X"][0], np.arange(6.0))
    bad = np.zeros(1, dtype=[("X", np.float64, (4,))])
    with pytest.raises(ConfigError, match=r"record.*\(6,\) float64 field 'X'"):
        f.keep_state_in(bad, "X")
    with pytest.raises(ConfigError, match=r"field 'Y'"):
        f.keep_state_in(rec, "Y")
