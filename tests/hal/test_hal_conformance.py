"""Contract tests every Robot and ForceSensor backend must pass."""

import math

import numpy as np
import pytest
from netft_helpers import Manual

from forcectl.admittance import RobotModel
from forcectl.errors import InputError
from forcectl.hal import (
    ForceSensor,
    JointState,
    ReplayForceSensor,
    ReplayRobot,
    Robot,
    SimClock,
    SimulatedDrillSensor,
    SimulatedREMS,
    SimulatedWristSensor,
    WrenchSample,
)
from forcectl.hal.replay import sample_columns
from forcectl.io import SessionRecorder, read_recording

MODEL = RobotModel.rems()


class SimRobotRig:
    """Drives a SimulatedREMS at 1 kHz."""

    name = "SimulatedREMS"

    def __init__(self):
        self.robot = SimulatedREMS(MODEL, seed=1)

    def step(self, dt):
        self.robot.advance(dt)


class SimSensorRig:
    def __init__(self, cls):
        self.sensor = cls(seed=3)
        self.t = 0.0
        self.rng = np.random.default_rng(0)

    def step(self, dt):
        self.t += dt
        self.sensor.set_truth(self.t, 0.5 * self.rng.standard_normal(6) * np.r_[1, 1, 1, 0.01, 0.01, 0.01])


def record_session(path, seconds=1.0):
    """A short simulated session recorded with the replay columns."""
    robot = SimulatedREMS(MODEL, seed=2)
    wrist, drill = SimulatedWristSensor(seed=5, drop_rate=0.05), SimulatedDrillSensor(seed=6)
    rng = np.random.default_rng(7)
    meta = {"sensors": {"wrist": {"rate_hz": 200.0, "frame": "wrist_sensor"}, "drill": {"rate_hz": 200.0}}}
    with SessionRecorder(path, meta) as rec:
        for i in range(int(round(seconds / 1e-3))):
            t = i * 1e-3
            wrist.set_truth(t, rng.standard_normal(6) * 0.5)
            drill.set_truth(t, rng.standard_normal(6) * 0.1)
            if i % 2 == 0:
                state = robot.read_state()
                dq = 0.3 * MODEL.velocity_limits * np.sin(2 * np.pi * np.arange(1, 6) * t)
                robot.command_velocity(dq, t)
                rec.write_tick({"t": t, **sample_columns(state, wrist.latest(), drill.latest())})
            robot.advance(1e-3)
    return read_recording(path)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return record_session(tmp_path_factory.mktemp("replay") / "session.mcap")


class ReplayRobotRig:
    def __init__(self, recording):
        self.clock = SimClock()
        self.robot = ReplayRobot(recording, clock=self.clock, model=MODEL)

    def step(self, dt):
        self.clock.advance(dt)


class ReplaySensorRig:
    def __init__(self, recording, name):
        self.clock = SimClock()
        self.sensor = ReplayForceSensor(recording, name, clock=self.clock)

    def step(self, dt):
        self.clock.advance(dt)


class NetFTSensorRig:
    """A NetFTSensor on the loopback emulator at 200 Hz; each record is sent when the simulated clock reaches it."""

    def __init__(self):
        self.rng = np.random.default_rng(0)
        self.manual = Manual(lambda t: 0.5 * self.rng.standard_normal(6) * np.r_[1, 1, 1, 0.01, 0.01, 0.01])
        self.sensor = self.manual.sensor
        self.next_t = 0.0

    def step(self, dt):
        clock = self.manual.clock
        clock.advance(dt)
        while self.next_t <= clock.now() + 1e-12:
            self.manual.push(dt=0.0)
            self.next_t += 1.0 / self.manual.emu.rate_hz

    def close(self):
        self.manual.close()


ROBOT_RIGS = {"SimulatedREMS": lambda rec: SimRobotRig(), "ReplayRobot": ReplayRobotRig}
SENSOR_RIGS = {
    "SimulatedWristSensor": lambda rec: SimSensorRig(SimulatedWristSensor),
    "SimulatedDrillSensor": lambda rec: SimSensorRig(SimulatedDrillSensor),
    "ReplayForceSensor-wrist": lambda rec: ReplaySensorRig(rec, "wrist"),
    "ReplayForceSensor-drill": lambda rec: ReplaySensorRig(rec, "drill"),
    "NetFTSensor": lambda rec: NetFTSensorRig(),
}


@pytest.fixture(params=sorted(ROBOT_RIGS))
def robot_rig(request, recorded):
    return ROBOT_RIGS[request.param](recorded)


@pytest.fixture(params=sorted(SENSOR_RIGS))
def sensor_rig(request, recorded):
    rig = SENSOR_RIGS[request.param](recorded)
    yield rig
    if hasattr(rig, "close"):
        rig.close()


def drive(rig, seconds, command=None):
    states = []
    n = int(round(seconds / 1e-3))
    for i in range(n):
        if command is not None and i % 2 == 0:
            rig.robot.command_velocity(command, rig.robot.read_state().t)
        rig.step(1e-3)
        if i % 2 == 1:
            states.append(rig.robot.read_state())
    return states


def test_robot_declares_model_rate_and_limits(robot_rig):
    r = robot_rig.robot
    assert isinstance(r, Robot)
    assert r.control_rate_hz > 0
    nv = r.nv
    for arr in (r.q_lower, r.q_upper, r.velocity_limits):
        assert arr.shape == (nv,) and np.all(np.isfinite(arr))
    assert np.all(r.q_lower < r.q_upper) and np.all(r.velocity_limits > 0)
    assert len(r.joint_units) == nv and set(r.joint_units) <= {"m", "rad"}


def test_robot_states_monotonic(robot_rig):
    states = drive(robot_rig, 0.2, command=0.3 * robot_rig.robot.velocity_limits)
    assert all(isinstance(s, JointState) for s in states)
    t = np.array([s.t for s in states])
    seq = np.array([s.seq for s in states])
    assert np.all(np.diff(t) >= 0) and np.all(np.diff(seq) > 0)
    for s in states:
        assert s.q.shape == (robot_rig.robot.model.nq,) and s.dq.shape == (robot_rig.robot.nv,)
        assert not s.q.flags.writeable


def test_stop_really_stops(robot_rig):
    r = robot_rig.robot
    drive(robot_rig, 0.1, command=0.5 * r.velocity_limits)
    r.stop()
    assert r.is_stopped
    drive(robot_rig, 0.3, command=0.5 * r.velocity_limits)  # commands while stopped are ignored
    a = r.read_state()
    drive(robot_rig, 0.1)
    b = r.read_state()
    true_a = getattr(r, "true_state", a)
    np.testing.assert_allclose(np.abs(b.dq), 0.0, atol=5 * getattr(r, "velocity_noise", 0.0) + 1e-12)
    np.testing.assert_allclose(b.q, a.q, atol=10 * getattr(r, "encoder_noise", 0.0) + 1e-12)
    if hasattr(r, "true_state"):
        np.testing.assert_array_equal(r.true_state.dq, 0.0)
        np.testing.assert_array_equal(r.true_state.q, true_a.q)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("element", [0, 4])
def test_nonfinite_command_stops_and_names_dq(robot_rig, bad, element):
    r = robot_rig.robot
    drive(robot_rig, 0.05, command=0.5 * r.velocity_limits)
    dq = 0.1 * r.velocity_limits.copy()
    dq[element] = bad
    with pytest.raises(InputError) as info:
        r.command_velocity(dq, r.read_state().t)
    assert info.value.signal == "dq" and info.value.element == element
    assert r.is_stopped


def test_wrong_shape_command_stops(robot_rig):
    r = robot_rig.robot
    with pytest.raises(InputError, match="dq"):
        r.command_velocity(np.zeros(r.nv + 1), 0.0)
    assert r.is_stopped
    r.release()
    assert not r.is_stopped


def test_sensor_declares_units_frame_range(sensor_rig):
    s = sensor_rig.sensor
    assert isinstance(s, ForceSensor)
    assert s.name and s.frame and s.rate_hz > 0
    assert s.calibrated_range.shape == (6,) and np.all(s.calibrated_range > 0)
    assert s.units == ("N", "N", "N", "N*m", "N*m", "N*m")


def test_sensor_samples_monotonic_and_in_declared_frame(sensor_rig):
    s = sensor_rig.sensor
    got = []
    for _ in range(200):
        sensor_rig.step(1e-3)
        x = s.latest()
        if x is not None and (not got or got[-1] is not x):
            got.append(x)
    assert len(got) >= 0.2 * s.rate_hz * 0.8
    assert all(isinstance(x, WrenchSample) for x in got)
    assert np.all(np.diff([x.t for x in got]) > 0)
    assert np.all(np.diff([x.seq for x in got]) > 0)
    assert all(x.frame == s.frame and x.sensor == s.name and x.wrench.shape == (6,) for x in got)


def test_sensor_tare(sensor_rig):
    s = sensor_rig.sensor
    for _ in range(20):
        sensor_rig.step(1e-3)
    s.tare()
    assert s.is_tared
