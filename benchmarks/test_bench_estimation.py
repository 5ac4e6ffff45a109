"""Force estimation and recording costs, each against its baseline in the same run.

python -m pytest benchmarks/test_bench_estimation.py --benchmark-enable -q
"""

import json

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from forcectl.admittance import RobotModel
from forcectl.hal import ForceEstimator, WrenchSample
from forcectl.hal.filters import SteadyStateKalman, kalman_design
from forcectl.hal.wrench import WrenchModel
from forcectl.io import SessionRecorder

T = 1 / 200
MODEL = RobotModel.rems()


def filterpy_filter(n_axes):
    """The same constant-velocity filter as one filterpy KalmanFilter over n axes (block-diagonal)."""
    F, Q, _, _ = kalman_design(T, 0.005, 50.0)
    kf = KalmanFilter(dim_x=2 * n_axes, dim_z=n_axes)
    kf.F = np.kron(np.eye(n_axes), F)
    kf.Q = np.kron(np.eye(n_axes), Q)
    kf.H = np.kron(np.eye(n_axes), np.array([[1.0, 0.0]]))
    kf.R = np.eye(n_axes) * 0.005**2
    return kf


@pytest.mark.benchmark(group="kalman-1-axis")
def test_filterpy_predict_update_1_axis(benchmark):
    kf = filterpy_filter(1)
    z = np.array([0.1])

    def step():
        kf.predict()
        kf.update(z)

    benchmark(step)
    assert np.isfinite(kf.x).all()


@pytest.mark.benchmark(group="kalman-1-axis")
def test_steady_state_1_axis(benchmark):
    k = SteadyStateKalman(T, 0.005, 50.0, 1)
    z = np.array([0.1])
    k.update(z)
    benchmark(k.update, z)
    assert np.isfinite(k.value).all()


@pytest.mark.benchmark(group="kalman-9-axes")
def test_filterpy_predict_update_9_axes(benchmark):
    kf = filterpy_filter(9)
    z = np.full(9, 0.1)

    def step():
        kf.predict()
        kf.update(z)

    benchmark(step)
    assert np.isfinite(kf.x).all()


@pytest.mark.benchmark(group="kalman-9-axes")
def test_steady_state_9_axes(benchmark):
    k = SteadyStateKalman(T, 0.005, 50.0, 9)
    z = np.full(9, 0.1)
    k.update(z)
    benchmark(k.update, z)
    assert np.isfinite(k.value).all()


def _estimator_inputs(n, cls=ForceEstimator):
    wm = WrenchModel(MODEL)
    q = MODEL.q_neutral.copy()
    q[3] = 0.2
    est = cls(MODEL)
    w0 = wm.wrist(q, np.zeros(6), np.zeros(3))
    est.tare(
        q, WrenchSample("wrist", 0.0, 0, w0, "wrist_sensor"), WrenchSample("drill", 0.0, 0, np.zeros(6), "tool_tip")
    )
    rng = np.random.default_rng(0)
    ticks = []
    for i in range(n):  # 500 Hz calls, 200 Hz samples: a new sample on 2 of 5 calls
        t = (i + 1) * 0.002
        k = int(t / T)
        F_T = np.array([0.0, 0.0, 1.0])
        w = WrenchSample(
            "wrist",
            k * T,
            k,
            wm.wrist(q, np.r_[0.5, 0, 0, 0, 0, 0], F_T) + 0.02 * rng.standard_normal(6),
            "wrist_sensor",
        )
        d = WrenchSample("drill", k * T, k, np.r_[F_T, 0, 0, 0] + 0.005 * rng.standard_normal(6), "tool_tip")
        ticks.append((t, w, d))
    return est, q, ticks


@pytest.mark.benchmark(group="estimator-tick")
def test_estimator_update_500hz_kalman(benchmark):
    est, q, ticks = _estimator_inputs(20_200 if benchmark.enabled else 5)
    it = iter(ticks)

    def step():
        t, w, d = next(it)
        return est.update(t, q, w, d)

    e = benchmark.pedantic(step, rounds=20_000, iterations=1, warmup_rounds=100)
    assert np.isfinite(e.F_T).all()


@pytest.mark.benchmark(group="estimator-tick")
def test_estimator_update_500hz_kalman_with_tool_rotation(benchmark):
    """The controller passes the tool rotation it already computed (R_T=): no extra kinematics."""
    est, q, ticks = _estimator_inputs(20_200 if benchmark.enabled else 5)
    _, R = MODEL.tool_pose(q)
    it = iter(ticks)

    def step():
        t, w, d = next(it)
        return est.update(t, q, w, d, R_T=R)

    e = benchmark.pedantic(step, rounds=20_000, iterations=1, warmup_rounds=100)
    assert np.isfinite(e.F_T).all()


BLOCK = 500  # ticks per benchmark round: divide the times by 500 for the cost per tick
STRUCTS = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")


def _tick():
    rng = np.random.default_rng(1)
    tick = {
        "t": 0.0,
        "q": rng.standard_normal(5),
        "dq": rng.standard_normal(5),
        "F_W": rng.standard_normal(6),
        "F_D": rng.standard_normal(6),
        "F_H": rng.standard_normal(6),
        "F_T": rng.standard_normal(3),
        "force_norm": 0.7,
        "sigma": 1.7,
        "regime": "contact",
        "operating": "tegmen",
        "U": 0.8,
        "contact": True,
        "drill_on": True,
        "fault": "",
    }
    for n in STRUCTS:
        tick[f"d_{n}"] = float(rng.random())
        tick[f"injury_{n}"] = 3
    return tick


@pytest.mark.benchmark(group="recording-tick")
def test_baseline_one_json_message_per_tick(benchmark, tmp_path):
    """Baseline: flatten and json.dumps every tick into its own MCAP message."""
    from mcap.writer import Writer

    from forcectl.io.recording import flatten_tick

    fh = open(tmp_path / "base.mcap", "wb")
    w = Writer(fh)
    w.start()
    ch = w.register_channel("/tick", "json", w.register_schema("t", "jsonschema", b"{}"))
    tick = _tick()
    state = {"t": 0.0}

    def step():  # one second of ticks at 500 Hz
        for _ in range(BLOCK):
            state["t"] += 0.002
            tick["t"] = state["t"]
            ns = int(state["t"] * 1e9)
            w.add_message(ch, log_time=ns, data=json.dumps(flatten_tick(tick)).encode(), publish_time=ns)

    benchmark.pedantic(step, rounds=20, iterations=1)
    w.finish()
    fh.close()


@pytest.mark.parametrize("fmt", ["json", "binary", "per_tick"])
@pytest.mark.benchmark(group="recording-tick")
def test_session_recorder_write_tick(benchmark, tmp_path, fmt):
    rec = SessionRecorder(tmp_path / f"{fmt}.mcap", {"bench": True}, tick_format=fmt)
    tick = _tick()
    state = {"t": 0.0}

    def step():  # one second of ticks at 500 Hz, batch encoding and chunk flushes included
        for _ in range(BLOCK):
            state["t"] += 0.002
            tick["t"] = state["t"]
            rec.write_tick(tick)

    benchmark.pedantic(step, rounds=20, iterations=1)
    rec.close()
    assert rec.n_ticks >= 1


# -- the estimator before and after its named state, in one run --------------------------------------------

PACKED = "7fab309"  # the last commit with the packed float buffer (E and its _E_* offsets)


def _packed_estimator_class():
    """ForceEstimator as of PACKED, loaded from git into this process (skipped without the repository)."""
    import subprocess
    import sys
    import types
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(
            ["git", "show", f"{PACKED}:forcectl/hal/estimation.py"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"baseline {PACKED} not available ({exc})")
    mod = types.ModuleType("forcectl.hal._packed_estimation")
    mod.__package__ = "forcectl.hal"
    sys.modules[mod.__name__] = mod
    exec(compile(src, f"{PACKED}:forcectl/hal/estimation.py", "exec"), mod.__dict__)
    return mod.ForceEstimator


@pytest.mark.parametrize("version", ["packed", "named"])
@pytest.mark.benchmark(group="estimator-state")
def test_estimator_update_packed_vs_named_state(benchmark, version):
    """The same 500 Hz ticks through the packed-buffer estimator and the named-record one; same numbers."""
    n = 20_200 if benchmark.enabled else 80
    est, q, ticks = _estimator_inputs(n, _packed_estimator_class() if version == "packed" else ForceEstimator)
    ref, _, _ = _estimator_inputs(n)
    for t, w, d in ticks[:50]:  # both give the same estimates (bit for bit) before timing
        a, b = est.update(t, q, w, d), ref.update(t, q, w, d)
        np.testing.assert_array_equal(a.F_T, b.F_T)
        np.testing.assert_array_equal(a.F_H, b.F_H)
    it = iter(ticks[50:])

    def step():
        t, w, d = next(it)
        return est.update(t, q, w, d)

    rounds = min(20_000, n - 60)
    e = benchmark.pedantic(step, rounds=rounds, iterations=1, warmup_rounds=min(100, rounds // 2))
    assert np.isfinite(e.F_T).all()
