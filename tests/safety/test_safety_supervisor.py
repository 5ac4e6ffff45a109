import math

import numpy as np
import pytest

from forcectl.errors import InputError, SafetyFault, SolverError
from forcectl.hal.base import STATUS_GAUGE_ERROR, STATUS_SATURATED
from forcectl.safety import SafetyParams, SafetySupervisor, SensorReading

DT = 0.002
V = np.array([0.02, 0.02, 0.02, 0.25, 0.25])
LO = np.array([-0.05, -0.05, -0.05, -0.5236, -0.5236])
HI = -LO
J6 = np.array(
    [
        [1.0, 0, 0, 0, -0.15],
        [0, 1.0, 0, 0.15, 0],
        [0, 0, 1.0, 0, 0],
        [0, 0, 0, 1.0, 0],
        [0, 0, 0, 0, 1.0],
        [0, 0, 0, 0, 0],
    ]
)
G = np.array([0.005] * 3 + [0.1] * 3)
PINV = np.linalg.pinv(J6)
F_H = np.array([2.0, -1.0, 0.5, 0.01, 0.0, 0.0])
F_T = np.array([0.0, 0.0, 0.4])
D = np.array([3e-3, 4e-3, 5e-3, 0.0, 1e-3])


def make(**kw):
    sensors = kw.pop("sensors", ("wrist", "drill"))
    ranges = kw.pop("calibrated_ranges", None)
    p = SafetyParams(**kw)
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p, sensors=sensors, n_structures=5, calibrated_ranges=ranges)
    for s in sensors:
        sup.mark_tared(s)
    return sup


class Loop:
    """Drives a supervisor with 200 Hz sensor samples and a pseudo-inverse admittance law."""

    def __init__(self, sup, q=None):
        self.sup = sup
        self.q = np.zeros(5) if q is None else np.array(q, dtype=float)
        self.k = 0
        self.seq = {"wrist": 0, "drill": 0}
        self.sample_t = {"wrist": 0.0, "drill": 0.0}
        self.sup.engage(0.0, self.q)

    @property
    def t(self):
        return self.k * DT

    def samples(self, status=None, wrench=None, fresh=True):
        t = self.t
        out = {}
        for name in ("wrist", "drill"):
            if fresh and t - self.sample_t[name] >= 0.005 - 1e-12:
                self.seq[name] += 1
                self.sample_t[name] = t
            out[name] = SensorReading(
                name,
                self.seq[name],
                self.sample_t[name],
                (status or {}).get(name, 0),
                None if wrench is None else wrench.get(name),
            )
        return out

    def tick(self, F_H=F_H, F_T=F_T, q=None, distances=D, J=J6, samples=None, sigma=1.7, **skw):
        s = self.samples(**skw) if samples is None else samples
        chk = self.sup.check(self.t, self.q if q is None else q, F_H, F_T, distances, samples=s)
        if chk.proceed:
            out = self.sup.finish(PINV @ (sigma * G * chk.F_H), J, sigma=sigma)
        else:
            out = self.sup.finish(None, J)
        self.q = self.q + out.dq * DT
        self.k += 1
        return chk, out


def test_normal_ticks_proceed_and_report_limits():
    sup = make()
    loop = Loop(sup)
    for _ in range(10):
        chk, out = loop.tick()
        assert chk.proceed and not out.stopped and out.fault is None and out.drill_enabled
    np.testing.assert_array_equal(sup.velocity_limits, V)
    np.testing.assert_allclose(sup.acceleration_limits, V / 0.1)
    assert sup.cartesian_speed_limit == 0.05 and sup.force_limit == 5.0
    assert sup.state == "engaged"
    with pytest.raises(ValueError):
        out.dq[0] = 1.0  # read-only


SIGNALS = [("q", 5), ("F_H", 6), ("F_T", 3), ("distances", 5), ("J", 30), ("wrist", 6), ("drill", 6)]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "+inf", "-inf"])
@pytest.mark.parametrize(("signal", "n"), SIGNALS)
def test_non_finite_in_every_element_of_every_signal(signal, n, bad):
    for element in range(n):
        sup = make()
        loop = Loop(sup)
        for _ in range(5):
            loop.tick()
        args = {"F_H": F_H.copy(), "F_T": F_T.copy(), "q": loop.q.copy(), "distances": D.copy(), "J": J6.copy()}
        wrench = None
        if signal in args:
            flat = args[signal].reshape(-1)
            flat[element] = bad
        else:
            w = np.zeros(6)
            w[element] = bad
            wrench = {signal: w}
        chk, out = loop.tick(**args, wrench=wrench)
        assert not chk.proceed or signal == "J"  # J is checked when finishing
        assert np.array_equal(out.dq, np.zeros(5)), "a bad input never computes a motion"
        f = out.fault
        assert isinstance(f, SafetyFault)
        assert f.signal == signal and f.element == element
        assert (math.isnan(f.value) and math.isnan(bad)) or f.value == bad
        assert not out.drill_enabled and sup.state == "fault"
        assert f.history and f.history[-1].t == pytest.approx(f.t)


def test_non_finite_time_and_time_going_backwards():
    sup = make()
    loop = Loop(sup)
    loop.tick()
    chk = sup.check(math.nan, loop.q, F_H, F_T, D)
    out = sup.finish(None)
    assert out.fault.signal == "t" and np.array_equal(out.dq, np.zeros(5))
    sup2 = make()
    loop2 = Loop(sup2)
    loop2.tick()
    loop2.tick()
    sup2.check(0.0, loop2.q, F_H, F_T, D)
    assert sup2.finish(None).fault.signal == "t"
    del chk


def test_wrong_shapes_fault_with_the_shape():
    sup = make()
    loop = Loop(sup)
    _, out = loop.tick(F_H=np.zeros(3))
    assert out.fault.signal == "F_H" and out.fault.value == (3,)


def test_latched_fault_never_auto_resumes_and_reset_needs_the_cause_gone():
    sup = make()
    loop = Loop(sup)
    for _ in range(20):
        loop.tick()
    bad = F_T.copy()
    bad[1] = math.nan
    _, out = loop.tick(F_T=bad)
    fault = out.fault
    assert fault.signal == "F_T"
    with pytest.raises(SafetyFault, match="cause still present"):
        sup.reset()
    for _ in range(30):  # good inputs again: still latched, still zero, same fault
        _, out = loop.tick()
        assert out.fault is fault and np.array_equal(out.dq, np.zeros(5))
    sup.reset()  # the explicit reset: back to engaged, from zero velocity
    assert sup.state == "engaged" and sup.fault is None
    _, out = loop.tick()
    assert not out.stopped
    assert np.all(np.abs(out.dq) <= sup.limits.max_step() * (1 + 1e-12)), "the first command never jumps"
    sup.disengage()
    _, out = loop.tick()  # not engaged: zero
    assert out.stopped and np.array_equal(out.dq, np.zeros(5)) and out.fault is None
    sup.engage(loop.t, loop.q)
    _, out = loop.tick()
    assert not out.stopped and np.all(np.abs(out.dq) <= sup.limits.max_step() * (1 + 1e-12))


def test_engage_refused_while_faulted_and_with_bad_q():
    sup = make()
    loop = Loop(sup)
    loop.tick(q=np.full(5, math.nan))
    with pytest.raises(SafetyFault, match="engage refused"):
        sup.engage(loop.t, np.zeros(5))
    sup2 = make()
    with pytest.raises(SafetyFault) as exc:
        sup2.engage(0.0, [0, 0, math.inf, 0, 0])
    assert exc.value.signal == "q" and exc.value.element == 2
    with pytest.raises(SafetyFault) as exc:
        sup2.engage(0.0, [0, 0, 0, 1.0, 0])
    assert exc.value.element == 3 and exc.value.limit == (LO[3], HI[3])
    assert sup2.fault is None  # a refusal is not a latched fault


def test_ring_buffer_holds_the_last_50_ticks_oldest_first():
    sup = make()
    loop = Loop(sup)
    for _ in range(120):
        loop.tick()
    _, out = loop.tick(q=np.full(5, math.nan))
    h = out.fault.history
    assert len(h) == 50
    ts = [r.t for r in h]
    assert ts == sorted(ts) and ts[-1] == pytest.approx(out.fault.t) and ts[0] == pytest.approx(out.fault.t - 49 * DT)
    assert h[-1].stopped and "q[0]" in h[-1].event
    assert not h[-2].stopped and h[-2].dq_des is not None


def test_engage_refused_without_tare_and_tare_refused_while_moving():
    p = SafetyParams()
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p, sensors=("wrist", "drill"))
    with pytest.raises(SafetyFault, match="no valid tare") as exc:
        sup.engage(0.0, np.zeros(5))
    assert exc.value.signal == "wrist"
    with pytest.raises(InputError):
        sup.mark_tared("wrist", dq_measured=[0.01, 0, 0, 0, 0])
    sup.mark_tared("wrist", dq_measured=np.zeros(5))
    sup.mark_tared("drill")
    sup.engage(0.0, np.zeros(5))
    with pytest.raises(InputError):
        sup.mark_tared("wrist")  # engaged
    # without the requirement, engaging needs no tare
    p2 = SafetyParams(require_tare=False)
    SafetySupervisor(p2.resolve(V, LO, HI, DT), p2, sensors=("wrist",)).engage(0.0, np.zeros(5))


def test_status_error_stops_and_latches():
    sup = make()
    loop = Loop(sup)
    for _ in range(5):
        loop.tick()
    _, out = loop.tick(status={"drill": STATUS_GAUGE_ERROR})
    assert out.fault.signal == "drill" and out.fault.value == STATUS_GAUGE_ERROR
    assert np.array_equal(out.dq, np.zeros(5))
    with pytest.raises(SafetyFault):
        sup.reset()
    loop.tick()
    sup.reset()  # OK status again: the cause is gone
    assert sup.state == "engaged"


def test_saturation_stays_latched_until_re_tare():
    sup = make()
    loop = Loop(sup)
    for _ in range(5):
        loop.tick()
    _, out = loop.tick(status={"wrist": STATUS_SATURATED})
    assert out.fault.signal == "wrist" and "saturated" in out.fault.reason
    for _ in range(5):
        loop.tick()  # the status clears, but saturation stays latched
    with pytest.raises(SafetyFault, match="re-tared"):
        sup.reset()
    assert not sup.is_tared("wrist")
    sup.disengage()
    sup.mark_tared("wrist")
    sup.reset()
    sup.engage(loop.t, loop.q)
    _, out = loop.tick()
    assert not out.stopped


def test_raw_reading_beyond_the_calibrated_range_is_saturation():
    rng = (10.0, 10.0, 10.0, 0.5, 0.5, 0.5)
    sup = make(calibrated_ranges={"drill": rng})
    loop = Loop(sup)
    loop.tick(wrench={"drill": np.array([0, 0, 10.4, 0, 0, 0])})
    assert sup.fault is None
    _, out = loop.tick(wrench={"drill": np.array([0, 0, 10.5, 0, 0, 0])})
    assert out.fault.signal == "drill" and out.fault.element == 2 and out.fault.limit == pytest.approx(10.5)


@pytest.mark.parametrize(
    ("kw", "signal"),
    [
        ({"F_H": np.array([160.0, 0, 0, 0, 0, 0])}, "F_H"),
        ({"F_H": np.array([0, 0, 0, 0, 16.0, 0])}, "F_H"),
        ({"F_T": np.array([0, 51.0, 0])}, "F_T"),
        ({"q": np.array([0, 0, 0.0525, 0, 0])}, "q"),
    ],
)
def test_over_range_conditions_are_debounced(kw, signal):
    sup = make()
    loop = Loop(sup)
    for _ in range(3):
        for _ in range(4):  # 4 consecutive ticks over the range: no fault (debounce 5)
            loop.tick(**kw)
        loop.tick()  # a good tick resets the count
    assert sup.fault is None
    outs = [loop.tick(**kw)[1] for _ in range(5)]
    assert [o.fault is None for o in outs] == [True] * 4 + [False]
    assert outs[-1].fault.signal == signal and outs[-1].fault.limit is not None


def test_force_spike_rides_through_and_sustained_force_stops():
    sup = make()
    loop = Loop(sup)
    for _ in range(30):
        loop.tick()
    spike = np.array([0, 0, 100.0])
    prev = sup.last_command
    for _ in range(2):  # one 200 Hz sample is seen by 2-3 control ticks
        _, out = loop.tick(F_T=spike)
        assert out.fault is None
        assert np.all(np.abs(out.dq - prev) <= sup.limits.max_step() * (1 + 1e-12))
        prev = out.dq
    loop.tick()  # the spike is over
    outs = [loop.tick(F_T=np.array([0, 0, 6.0]))[1] for _ in range(8)]
    faulted = [o.fault is not None for o in outs]
    assert faulted.index(True) == 6  # first tick more than 10 ms after the force went above 5 N
    f = outs[6].fault
    assert f.signal == "F_T" and f.limit == 5.0 and f.value == pytest.approx(6.0)


def test_hand_force_spike_moves_the_command_by_at_most_a_dt():
    sup = make()
    loop = Loop(sup)
    for _ in range(100):
        loop.tick(F_H=np.zeros(6))
    prev = sup.last_command
    _, out = loop.tick(F_H=np.array([100.0, 0, 0, 0, 0, 0]))
    assert out.fault is None
    assert np.max(np.abs(out.dq - prev) - sup.limits.max_step()) <= 1e-15


def test_solver_failure_zero_for_that_tick_and_latched_after_debounce():
    sup = make()
    loop = Loop(sup)
    for _ in range(10):
        loop.tick()
    err = SolverError("daqp", "infeasible", "velocity bounds + acceleration window")
    sup.check(loop.t, loop.q, F_H, F_T, D, samples=loop.samples())
    out = sup.solver_failed(err, J6)
    loop.k += 1
    assert np.array_equal(out.dq, np.zeros(5)) and out.fault is None and out.stopped
    assert "velocity bounds + acceleration window" in out.report
    _, out = loop.tick()  # recovers on the next tick, from zero, within the acceleration limit
    assert not out.stopped and np.all(np.abs(out.dq) <= sup.limits.max_step() * (1 + 1e-12))
    for _ in range(5):
        sup.check(loop.t, loop.q, F_H, F_T, D, samples=loop.samples())
        out = sup.solver_failed(err)
        loop.k += 1
    assert out.fault.signal == "solver" and "velocity bounds" in out.fault.reason
    # a non-finite solution counts as a solver failure
    sup2 = make()
    loop2 = Loop(sup2)
    sup2.check(0.002, loop2.q, F_H, F_T, D)
    out = sup2.finish(np.array([0, np.nan, 0, 0, 0]), J6)
    assert out.stopped and "solver" in out.report and np.array_equal(out.dq, np.zeros(5))


def test_stale_sensor_holds_zero_without_latching_then_resumes():
    sup = make()
    loop = Loop(sup)
    for _ in range(30):
        loop.tick()
    outs = [loop.tick(fresh=False)[1] for _ in range(7)]  # no new samples for 14 ms (+ up to 4 ms)
    stale = [o.hold for o in outs]
    first = stale.index(True)
    assert all(stale[first:]) and not any(o.fault for o in outs)
    assert all(np.array_equal(o.dq, np.zeros(5)) for o in outs[first:])
    age_at_first = (loop.k - 7 + first) * DT - max(loop.sample_t.values())
    assert age_at_first > 0.010 and age_at_first - DT <= 0.010 + 1e-9  # zero on the next tick after 10 ms
    _, out = loop.tick()  # fresh again: moves, from zero within the acceleration limit
    assert not out.stopped and np.all(np.abs(out.dq) <= sup.limits.max_step() * (1 + 1e-12))
    for _ in range(11):
        _, out = loop.tick(fresh=False)
    assert out.fault is not None and out.fault.signal in ("wrist", "drill")
    assert out.fault.limit == 0.020


def test_deadline_misses_latch_a_fault():
    sup = make()
    loop = Loop(sup)
    for _ in range(4):
        loop.tick()
        st = sup.report_tick_time(loop.t, loop.t + 0.0045)
        assert st.missed and sup.fault is None
    loop.tick()
    sup.report_tick_time(loop.t, loop.t + 0.001)  # on time: run reset
    for _ in range(5):
        loop.tick()
        sup.report_tick_time(loop.t, loop.t + 0.0045)
    assert sup.fault.signal == "deadline" and sup.fault.limit == pytest.approx(0.004)
    _, out = loop.tick()
    assert np.array_equal(out.dq, np.zeros(5))
    with pytest.raises(SafetyFault, match="deadline"):
        sup.reset()
    sup.report_tick_time(loop.t, loop.t + 0.001)
    loop.tick()
    sup.reset()


def test_counts_lost_duplicated_out_of_order():
    sup = make()
    loop = Loop(sup)
    r = [SensorReading("wrist", s, t) for s, t in [(1, 0.0), (2, 0.005), (5, 0.02), (5, 0.021), (4, 0.015)]]
    for i, reading in enumerate(r):
        sup.check(0.002 * (i + 1), loop.q, F_H, F_T, D, samples=[reading])
        sup.finish(None)
    c = sup.counts("wrist")
    assert (c.lost, c.duplicated, c.out_of_order) == (2, 1, 1)


def test_finish_requires_check():
    sup = make()
    with pytest.raises(Exception, match="check"):
        sup.finish(np.zeros(5), J6)


def test_force_estimate_as_samples():
    from forcectl.hal import ForceEstimate

    sup = make()
    sup.engage(0.0, np.zeros(5))

    def est(t, seq, age, status=0):
        return ForceEstimate(t, F_H, F_T, age, age, seq, seq, status, 0)

    J = J6
    for k in range(10):
        t = k * DT
        chk = sup.check(t, np.zeros(5), F_H, F_T, D, samples=est(t, k // 2, t - (k // 2) * 0.004))
        assert chk.proceed
        sup.finish(np.zeros(5), J)
    chk = sup.check(10 * DT, np.zeros(5), F_H, F_T, D, samples=est(10 * DT, 5, 0.0, STATUS_GAUGE_ERROR))
    out = sup.finish(np.zeros(5), J)
    assert out.fault.signal == "wrist" and out.fault.value == STATUS_GAUGE_ERROR
    # a sensor without any sample yet (seq None) ages from engage and is lost after 20 ms
    sup2 = make()
    sup2.engage(0.0, np.zeros(5))
    outs = []
    for k in range(12):
        sup2.check(k * DT, np.zeros(5), F_H, F_T, D, samples=est(k * DT, None, math.inf))
        outs.append(sup2.finish(np.zeros(5), J))
    assert [o.hold for o in outs[:6]] == [False] * 6 and outs[6].hold and outs[-1].fault.signal == "wrist"


def test_controller_exposes_the_limits_and_refuses_inconsistent_configuration():
    from forcectl.admittance import RobotModel
    from forcectl.config import GainParams, StructureTable
    from forcectl.controller import SituationalAwareController
    from forcectl.errors import ConfigError

    model = RobotModel.rems()
    ctl = SituationalAwareController(model, safety=SafetyParams(cartesian_speed_limit=0.03, force_limit=4.0))
    np.testing.assert_array_equal(ctl.velocity_limits, model.velocity_limits)
    np.testing.assert_allclose(ctl.acceleration_limits, np.asarray(model.velocity_limits) / 0.1)
    assert ctl.cartesian_speed_limit == 0.03 and ctl.force_limit == 4.0
    with pytest.raises(ConfigError) as exc:  # C >= U for a structure
        SituationalAwareController(model, gains=GainParams(contact_threshold=0.9))
    assert exc.value.parameter == "gains.contact_threshold"
    with pytest.raises(ConfigError) as exc:
        SituationalAwareController(model, table=StructureTable.default().with_thresholds({"tegmen": 0.25}))
    assert exc.value.parameter == "gains.contact_threshold"
    with pytest.raises(ConfigError) as exc:
        SituationalAwareController(model, safety=SafetyParams(velocity_limits=(1.0,)))
    assert exc.value.parameter == "safety.velocity_limits[0]"
    with pytest.raises(ConfigError):
        SituationalAwareController(model, safety="strict")


def test_controller_with_a_supervisor_refuses_to_engage_without_tare_and_reports_drill_off():
    from forcectl.admittance import RobotModel
    from forcectl.controller import SituationalAwareController

    model = RobotModel.rems()
    sup = SafetySupervisor.for_model(model, SafetyParams(), sensors=("wrist", "drill"), n_structures=5)
    ctl = SituationalAwareController(model, safety=sup)
    q = np.asarray(model.q_neutral, dtype=float)
    with pytest.raises(SafetyFault, match="tare"):
        ctl.engage(0.0, q)
    sup.mark_tared("wrist")
    sup.mark_tared("drill")
    ctl.engage(0.0, q)
    fresh = {"wrist": SensorReading("wrist", 1, 0.0), "drill": SensorReading("drill", 1, 0.0)}
    r = ctl.step(0.0, q, F_H, F_T, D, samples=fresh)
    assert not r.stopped and r.drill_enabled
    bad = {"wrist": SensorReading("wrist", 2, 0.002, STATUS_GAUGE_ERROR), "drill": SensorReading("drill", 2, 0.002)}
    r = ctl.step(0.002, q, F_H, F_T, D, samples=bad)
    assert r.fault.signal == "wrist" and r.stopped and not r.drill_enabled and not np.any(r.dq)
    assert ctl.fault is r.fault
    with pytest.raises(SafetyFault, match="reset refused"):
        ctl.reset()
    ok = {"wrist": SensorReading("wrist", 3, 0.004), "drill": SensorReading("drill", 3, 0.004)}
    r = ctl.step(0.004, q, F_H, F_T, D, samples=ok)
    assert r.fault is not None  # never auto-resumes
    ctl.reset()
    r = ctl.step(
        0.006,
        q,
        F_H,
        F_T,
        D,
        samples={"wrist": SensorReading("wrist", 4, 0.006), "drill": SensorReading("drill", 4, 0.006)},
    )
    assert r.fault is None and r.drill_enabled and np.all(np.abs(r.dq) <= sup.limits.max_step() * (1 + 1e-12))


def test_finite_stop_deceleration_ramps_down_on_a_fault_keeping_the_direction():
    decel = np.array([1.0, 1.0, 1.0, 12.5, 12.5])
    sup = make(acceleration_limits=(0.2, 0.2, 0.2, 2.5, 2.5), stop_deceleration=tuple(decel))
    loop = Loop(sup)
    for _ in range(100):
        loop.tick()
    prev = sup.last_command
    assert np.max(np.abs(prev) / decel) > 5 * DT  # a ramp of several ticks
    bad = F_T.copy()
    bad[0] = math.nan
    outs = [loop.tick(F_T=bad if k == 0 else F_T)[1] for k in range(40)]
    assert all(o.stopped and o.fault is not None and not o.drill_enabled for o in outs)
    n_ramp = 0
    for o in outs:
        assert np.all(np.abs(o.dq - prev) <= decel * DT * (1 + 1e-9))
        if np.any(o.dq):
            n_ramp += 1
            cos = o.dq @ prev / (np.linalg.norm(o.dq) * np.linalg.norm(prev))
            assert cos == pytest.approx(1.0)  # path-preserving
        prev = o.dq
    assert n_ramp >= 5 and not np.any(outs[-1].dq)


@pytest.mark.parametrize("samples", [None, {}], ids=["none", "empty-dict"])
def test_no_samples_checks_no_freshness_an_empty_dict_ages_every_sensor(samples):
    """samples=None hands the tick kernel no samples: no sensor ages. An empty dict is sensor
    information without a new sample: every registered sensor goes stale (hold), then lost (fault)."""
    sup = make()
    q = np.zeros(5)
    sup.engage(0.0, q)
    holds, fault = 0, None
    for k in range(1, 200):  # 0.4 s without a sample
        chk = sup.check(k * DT, q, F_H, F_T, D, samples=samples)
        out = sup.finish(PINV @ (1.7 * G * chk.F_H), J6, sigma=1.7) if chk.proceed else sup.finish(None, J6)
        holds += chk.hold
        fault = fault or out.fault
    if samples is None:
        assert holds == 0 and fault is None and out.drill_enabled and chk.proceed
    else:
        assert holds > 0 and fault is not None and fault.signal in ("wrist", "drill")
        assert "within the fault deadline" in fault.reason
