"""ControlLoop on a SimClock: the tick, the recording columns, events, subscribers, stop."""

import threading
import time

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.errors import ConfigError
from forcectl.hal import Fault, SimClock, SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
from forcectl.io.recording import SessionRecorder, read_recording
from forcectl.loop import ControlLoop, LoopEvent, LoopTick
from forcectl.safety import SafetySupervisor
from forcectl.safety.injection import _SampleForces

DIST = np.array([3e-3, 4e-3, 5e-3, -1e-4, 1e-3])
DT = 1 / 500


@pytest.fixture(scope="module")
def model():
    return RobotModel.rems()


class Bench:
    """A controller without a twin, the simulated REMS and sensors, a SimClock; hand push and drill load."""

    def __init__(self, model, *, drill_faults=(), recorder=None, drill_load=0.5):
        self.wrist = SimulatedWristSensor(seed=0)
        self.drill = SimulatedDrillSensor(seed=1, faults=list(drill_faults))
        self.robot = SimulatedREMS(model, seed=0)
        sup = SafetySupervisor.for_model(
            model,
            None,
            DT,
            sensors=("wrist", "drill"),
            calibrated_ranges={"wrist": self.wrist.calibrated_range, "drill": self.drill.calibrated_range},
            n_structures=5,
        )
        self.ctl = SituationalAwareController(model, safety=sup, dt=DT)
        self.clock = SimClock(0.0)
        self.loop = ControlLoop(
            self.ctl,
            self.robot,
            self.wrist,
            self.drill,
            estimator=_SampleForces(self.wrist, self.drill),
            clock=self.clock,
            distances=DIST,
            recorder=recorder,
        )
        self.t_phys = 0.0
        self.load = 0.0
        self.drill_load = drill_load

    def physics_to(self, t):
        while self.t_phys < t - 1e-12:
            self.t_phys = min(self.t_phys + 1e-3, t)
            self.robot.advance(1e-3)
            self.wrist.set_truth(self.t_phys, np.r_[2.0 * self.load, self.load, -1.5 * self.load, 0, 0, 0])
            self.drill.set_truth(self.t_phys, np.r_[0, 0, self.drill_load * self.load, 0, 0, 0])

    def start(self):
        self.physics_to(0.05)
        self.clock.set(0.05)
        self.loop.tare([], [], state=self.robot.true_state)
        self.loop.engage()
        self.load = 1.0

    def run(self, seconds):
        return self.loop.run_until(self.clock.now() + seconds, self.physics_to)


def test_ticks_move_the_robot_and_carry_the_interface_fields(model):
    b = Bench(model)
    b.start()
    b.run(0.2)
    tick = b.loop.last
    assert isinstance(tick, LoopTick) and tick.engaged and tick.fault is None
    assert np.any(tick.dq != 0) and tick.period_s == pytest.approx(DT)
    assert tick.compute_s == 0.0  # nothing advanced the SimClock inside the tick
    assert tick.F_H.shape == (6,) and tick.F_T.shape == (3,) and tick.tip_base.shape == (3,)
    assert tick.tip_patient is None and np.array_equal(tick.distances, DIST)
    assert tick.drill_on and tick.drill_enabled and not tick.recovery
    assert b.loop.n_ticks == 101
    assert np.array_equal(b.robot.commanded_velocity, tick.dq)


def test_the_first_period_is_nan_and_the_loop_needs_distances_without_a_twin(model):
    b = Bench(model)
    b.start()
    b.loop.tick()
    assert np.isnan(b.loop.last.period_s)
    with pytest.raises(ConfigError, match="distances"):
        ControlLoop(b.ctl, b.robot, b.wrist, b.drill, estimator=_SampleForces(b.wrist, b.drill), clock=b.clock)
    with pytest.raises(ConfigError, match="robot"):
        ControlLoop(b.ctl, object(), b.wrist, b.drill, estimator=None, clock=b.clock, distances=DIST)


def test_recording_has_the_new_columns_and_the_fault_event(model, tmp_path):
    path = tmp_path / "loop.mcap"
    rec = SessionRecorder(path, {"test": 1}, tick_format="binary")
    fault = Fault("nan", 0.1505, 0.0, element=2)
    b = Bench(model, drill_faults=(fault,), recorder=rec)
    b.start()
    b.run(0.2)
    rec.close()
    r = read_recording(path)
    for col in ("tip_patient_0", "tip_patient_2", "period_s", "compute_s", "recovery", "d_tegmen", "F_W_5", "fault"):
        assert col in r.ticks.columns
    assert len(r.ticks) == b.loop.n_ticks
    assert np.allclose(r.ticks["period_s"].iloc[1:], DT)
    kinds = list(r.events["kind"])
    assert kinds[:2] == ["tare", "engage"] and "fault" in kinds
    ev = r.events[r.events["kind"] == "fault"].iloc[0]
    assert ev["signal"] == "drill" and ev["element"] == 2
    assert ev["t"] == pytest.approx(0.156, abs=1e-3)  # measured at 155 ms, delivered 1 ms later
    assert (r.ticks["fault"] != "").sum() > 0 and not r.ticks["drill_on"].iloc[-1]


def test_reset_and_regime_events_and_the_drill_interlock(model):
    b = Bench(model, drill_load=4.0)  # |F_T| 4 N: above the bone threshold (decay)
    seen = []

    class Sink:
        def on_tick(self, tick):
            pass

        def on_event(self, event):
            seen.append(event)

    sub = b.loop.subscribe(Sink())
    b.start()
    b.run(0.05)
    b.ctl.safety.trip("test", "operator test fault")
    b.run(0.01)
    assert b.loop.fault is not None and not b.loop.drill_on
    assert b.loop.reset()  # no cause left: the reset succeeds
    b.run(0.01)
    assert b.loop.drill_on
    b.loop.close()
    assert sub.closed
    kinds = [e.kind for e in seen]
    assert {"engage", "regime", "fault", "reset"} <= set(kinds)
    assert all(isinstance(e, LoopEvent) for e in seen)


def test_a_slow_subscriber_never_delays_the_tick_and_its_drops_are_counted(model):
    b = Bench(model)
    gate = threading.Event()
    got = []

    class Slow:
        def on_tick(self, tick):
            gate.wait(5.0)
            got.append(tick.t)

        def on_event(self, event):
            pass

    sub = b.loop.subscribe(Slow(), queue_size=8)
    b.start()
    t0 = time.perf_counter()
    n = b.run(0.2)
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0  # the blocked subscriber did not hold the ticks
    assert sub.dropped > 0 and sub.dropped <= n
    gate.set()
    b.loop.close()
    assert len(got) + sub.dropped >= n - 1 and got == sorted(got)


def test_a_failing_subscriber_is_counted_and_delivery_goes_on(model):
    b = Bench(model)

    class Broken:
        def __init__(self):
            self.n = 0

        def on_tick(self, tick):
            self.n += 1
            raise RuntimeError("bug")

        def on_event(self, event):
            pass

    s = Broken()
    sub = b.loop.subscribe(s)
    b.start()
    b.run(0.02)
    b.loop.close()
    assert sub.errors == s.n > 5 and isinstance(sub.last_error, RuntimeError)


def test_stop_commands_zero_switches_the_drill_off_and_disengages(model):
    b = Bench(model)
    b.start()
    b.run(0.2)
    b.loop.stop("test")
    assert not b.loop.engaged and b.robot.is_stopped and not b.loop.drill_on
    assert not np.any(b.robot.commanded_velocity)
    b.run(0.02)  # ticks after the stop command nothing
    assert not np.any(b.loop.last.dq) and b.loop.last.stopped


def test_an_estimator_error_latches_a_fault_and_stops(model):
    b = Bench(model)

    class Bad(_SampleForces):
        def update(self, t, q, wrist, drill):
            from forcectl.errors import SensorFault

            raise SensorFault("wrist", "no valid tare")

    b.start()
    b.run(0.05)
    b.loop.estimator = Bad(b.wrist, b.drill)
    b.run(0.01)
    assert b.loop.fault is not None and b.loop.fault.signal == "wrist"
    assert not np.any(b.loop.last.dq)


def test_late_ticks_on_the_schedule_latch_the_deadline_fault(model):
    """A paced tick is timed from its deadline: five late starts in a row are the safety layer's deadline fault."""
    b = Bench(model)
    b.start()
    b.run(0.05)
    for _ in range(6):
        t = b.clock.now() + DT
        b.clock.set(t)
        b.physics_to(t)
        b.loop.tick(scheduled=t - 5e-3)  # started 5 ms after its deadline (limit: 2 periods = 4 ms)
    b.run(0.01)
    assert b.loop.fault is not None and b.loop.fault.signal == "deadline"
    assert not np.any(b.loop.last.dq)


def test_deadline_summary_of_a_recording(model, tmp_path):
    from forcectl.deadlines import deadline_summary

    path = tmp_path / "d.mcap"
    rec = SessionRecorder(path, {"rates_hz": {"control": 500.0}}, tick_format="binary")
    b = Bench(model, recorder=rec)
    b.start()
    b.run(0.1)
    t = b.clock.now() + 0.01  # one 10 ms gap: an overrun
    b.clock.set(t)
    b.physics_to(t)
    b.loop.tick()
    b.run(0.02)
    rec.close()
    s = deadline_summary(read_recording(path))
    assert s.nominal_s == pytest.approx(DT) and s.period_p50_s == pytest.approx(DT)
    assert s.period_max_s == pytest.approx(0.01) and s.overruns == 1
    assert s.overrun_times_s[0] == pytest.approx(0.1 + 0.01, abs=1e-9)
    assert s.compute_max_s == 0.0
    assert "p99.9" in s.row()


def test_batched_events_are_one_chunk_and_read_back_like_single_writes(tmp_path):
    path = tmp_path / "events.mcap"
    rec = SessionRecorder(path, {"test": 1}, tick_format="binary")
    rec.write_tick({"t": 0.0, "x": 1.0})
    rec.write_event(0.001, "fault", "stale wrist", signal="wrist")
    chunks = rec.n_chunks
    rec.write_events([(0.002, "regime", "free -> contact", {"regime": "contact"}), (0.004, "stale", "", {})])
    assert rec.n_chunks == chunks + 1  # the pending ticks were written before: one chunk for both events
    rec.write_events([])
    assert rec.n_chunks == chunks + 1
    with pytest.raises(Exception, match="finite"):
        rec.write_events([(0.005, "regime", "", {}), (float("nan"), "stale", "", {})])
    rec.close()
    r = read_recording(path)
    assert list(r.events["kind"]) == ["fault", "regime", "stale"]  # the refused batch wrote nothing
    assert list(r.events["t"]) == pytest.approx([0.001, 0.002, 0.004])
    assert r.events["regime"].iloc[1] == "contact" and r.events["signal"].iloc[0] == "wrist"
    assert len(r.ticks) == 1
