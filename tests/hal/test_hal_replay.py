import math

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import RecordingError, SensorFault
from forcectl.hal import (
    Fault,
    ForceEstimator,
    ReplayForceSensor,
    ReplayRobot,
    SimClock,
    SimulatedDrillSensor,
    SimulatedREMS,
    SimulatedWristSensor,
)
from forcectl.hal.base import STATUS_GAUGE_ERROR
from forcectl.hal.replay import sample_columns
from forcectl.hal.wrench import WrenchModel
from forcectl.io import SessionRecorder, read_recording

MODEL = RobotModel.rems()


def simulate(path, seconds=0.6):
    """Closed loop: REMS + sensors + estimator, recorded; returns the live log."""
    wm = WrenchModel(MODEL)
    robot = SimulatedREMS(MODEL, seed=1)
    wrist = SimulatedWristSensor(seed=2, drop_rate=0.1, faults=[Fault("status", 0.3, 0.02, status=STATUS_GAUGE_ERROR)])
    drill = SimulatedDrillSensor(seed=3, faults=[Fault("stuck", 0.2, 0.03)])
    est = ForceEstimator(MODEL)
    live = []
    with SessionRecorder(path, {"seed": 1}) as rec:
        for i in range(int(round(seconds / 1e-3))):
            t = i * 1e-3
            q = robot.true_state.q
            F_H = np.array([0.5 * math.sin(5 * t), 0.2, -0.3, 0.0, 0.01, 0.0])
            F_T = np.array([0.0, 0.0, 1.0 + 0.5 * math.sin(7 * t)]) if t > 0.1 else np.zeros(3)
            wrist.set_truth(t, wm.wrist(q, F_H if t > 0.1 else np.zeros(6), F_T))
            drill.set_truth(t, wm.drill(q, F_T))
            if i % 2 == 0:
                state = robot.read_state()
                if i == 40:
                    est.tare(state.q, wrist.latest(), drill.latest())
                if est.is_tared:
                    e = est.update(t, state.q, wrist.latest(), drill.latest())
                    live.append((t, e.F_T.copy(), e.F_H.copy(), e.wrist_seq, e.drill_seq))
                dq = 0.2 * MODEL.velocity_limits * math.sin(3 * t)
                robot.command_velocity(dq, t)
                rec.write_tick({"t": t, "dq_cmd": dq, **sample_columns(state, wrist.latest(), drill.latest())})
            robot.advance(1e-3)
    return live


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rep") / "s.mcap"
    live = simulate(path)
    return read_recording(path), live


def test_replay_through_the_estimator_reproduces_the_live_estimates(session):
    rec, live = session
    clock = SimClock()
    robot = ReplayRobot(rec, clock=clock, model=MODEL)
    wrist = ReplayForceSensor(rec, "wrist", clock=clock)
    drill = ReplayForceSensor(rec, "drill", clock=clock)
    est = ForceEstimator(MODEL)
    out = []
    for i in range(len(rec.ticks)):
        clock.set(i * 0.002)
        state = robot.read_state()
        if i == 20:
            est.tare(state.q, wrist.latest(), drill.latest())
        if est.is_tared:
            e = est.update(clock.now(), state.q, wrist.latest(), drill.latest())
            out.append((clock.now(), e.F_T, e.F_H, e.wrist_seq, e.drill_seq))
    assert len(out) == len(live)
    for (t0, ft0, fh0, ws0, ds0), (t1, ft1, fh1, ws1, ds1) in zip(live, out, strict=True):
        assert t0 == pytest.approx(t1)
        assert (ws0, ds0) == (ws1, ds1)
        np.testing.assert_array_equal(ft0, ft1)
        np.testing.assert_array_equal(fh0, fh1)


def test_replayed_samples_keep_gaps_repeats_and_status(session):
    rec, _ = session
    clock = SimClock()
    wrist = ReplayForceSensor(rec, "wrist", clock=clock)
    drill = ReplayForceSensor(rec, "drill", clock=clock)
    assert wrist.frame == "wrist_sensor" and drill.frame == "tool_tip"
    assert wrist.rate_hz == pytest.approx(200.0)
    ws, ds = [], []
    for i in range(len(rec.ticks)):
        clock.set(i * 0.002)
        ws.append(wrist.latest())
        ds.append(drill.latest())
    seqs = sorted({s.seq for s in ws if s is not None})
    assert np.any(np.diff(seqs) > 1)  # dropped samples leave gaps
    assert any(s is not None and s.status == STATUS_GAUGE_ERROR for s in ws)
    # the stuck drill repeated the same sequence number for 30 ms
    d_seq = [s.seq for s in ds if s is not None]
    runs = np.diff(np.flatnonzero(np.diff(d_seq) != 0))
    assert runs.max() >= 12  # >= 24 ms at 2 ms ticks
    np.testing.assert_array_equal(rec.ticks["F_W_seq"].to_numpy()[1:], [s.seq for s in ws[1:]])


def test_replay_robot_states_and_commands(session):
    rec, _ = session
    clock = SimClock()
    robot = ReplayRobot(rec, clock=clock, model=MODEL)
    assert robot.control_rate_hz == pytest.approx(500.0)
    for i in (0, 10, 100):
        clock.set(i * 0.002 + 0.0005)  # between ticks: the newest recorded state
        st = robot.read_state()
        assert st.t == pytest.approx(i * 0.002)
        np.testing.assert_array_equal(st.q, rec.ticks[[f"q_{j}" for j in range(5)]].to_numpy()[i])
    robot.command_velocity(np.full(5, 0.01), clock.now())
    assert len(robot.commands) == 1 and robot.commands[0][1][0] == 0.01
    robot.stop()
    a = robot.read_state()
    clock.advance(0.1)
    b = robot.read_state()
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(b.dq, 0.0)
    robot.release()
    assert robot.read_state().t == pytest.approx(clock.now(), abs=0.002)


def test_replay_without_sequence_columns(tmp_path):
    path = tmp_path / "plain.mcap"
    with SessionRecorder(path, {}) as rec:
        for i in range(20):
            w = np.full(6, float(i // 3))  # a new value every third tick
            rec.write_tick({"t": i * 0.002, "q": np.zeros(5), "dq": np.zeros(5), "F_W": w, "F_D": w})
    r = read_recording(path)
    clock = SimClock()
    s = ReplayForceSensor(r, "wrist", clock=clock)
    assert s.n_samples == 7
    assert s.rate_hz == pytest.approx(6 / 0.036)  # mean spacing of the 7 samples (one every 6 ms)
    clock.set(0.0065)
    x = s.latest()
    assert x.seq == 1 and x.t == pytest.approx(0.006) and x.wrench[0] == 1.0
    s.tare()
    clock.set(0.012)
    assert s.latest().wrench[0] == 1.0  # 2.0 - tare offset 1.0


def test_replay_errors(tmp_path):
    path = tmp_path / "bad.mcap"
    with SessionRecorder(path, {}) as rec:
        rec.write_tick({"t": 0.0, "x": 1.0})
    r = read_recording(path)
    clock = SimClock()
    with pytest.raises(RecordingError, match="F_W_0"):
        ReplayForceSensor(r, "wrist", clock=clock)
    with pytest.raises(RecordingError, match="unknown sensor"):
        ReplayForceSensor(r, "elbow", clock=clock)
    with pytest.raises(RecordingError, match="q_0"):
        ReplayRobot(r, clock=clock, model=MODEL)
    with pytest.raises(RecordingError, match="no such file"):
        ReplayRobot(tmp_path / "missing.mcap", clock=clock, model=MODEL)
    empty = tmp_path / "e.mcap"
    with SessionRecorder(empty, {}) as rec:
        rec.write_tick({"t": 0.0, "q": np.zeros(5), "dq": np.zeros(5), "F_W": np.full(6, np.nan)})
    s = ReplayForceSensor(read_recording(empty), "wrist", clock=clock)
    with pytest.raises(SensorFault):
        s.tare()
