"""Fault injection against the simulated backends (SimulatedREMS, simulated wrist/drill sensors, SimClock)."""

import math

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.hal import Fault
from forcectl.hal.base import STATUS_COMMS_ERROR, STATUS_OVERTEMPERATURE
from forcectl.safety.injection import Scenario, run_scenario, single_fault_matrix, standard_scenarios

T_ON = 0.05 + 0.0201  # warm-up + onset used for the per-element runs


@pytest.fixture(scope="module")
def model():
    return RobotModel.rems()


@pytest.fixture(scope="module")
def matrix():
    return single_fault_matrix(seed=0)


def test_single_fault_matrix_every_fault_reaches_its_safe_state_within_its_deadline(matrix):
    assert len(matrix) == len(standard_scenarios())
    bad = [
        (r.scenario.name, r.reaction_s, r.scenario.deadline_s, r.violations[:2], r.stale_motion[:2])
        for r in matrix
        if not r.ok
    ]
    assert not bad


def test_single_fault_matrix_no_tick_moves_outside_the_limits(matrix, model):
    for r in matrix:
        assert r.violations == [], r.scenario.name
        assert r.stale_motion == [], r.scenario.name
        assert r.max_step <= 1.0 + 1e-9
        assert r.max_tip_speed <= 0.05 * (1 + 1e-9)


def test_matrix_faults_name_the_right_signal_and_carry_the_history(matrix):
    for r in matrix:
        sc = r.scenario
        if sc.expect != "fault":
            continue
        assert r.fault is not None and r.fault.signal == sc.signal, sc.name
        assert 0 < len(r.fault.history) <= 50
        # the history ends with the faulting tick (for a deadline fault: the next tick, the first stopped one)
        lag = r.fault.history[-1].t - r.fault.t
        assert lag == pytest.approx(0.0, abs=1e-12) or (sc.signal == "deadline" and 0 < lag <= 0.005 + 1e-9)
        assert r.fault.history[-1].stopped
        assert math.isfinite(r.fault.t)


def test_ride_through_rows_never_stop(matrix):
    rides = [r for r in matrix if r.scenario.expect == "ride"]
    assert {r.scenario.name for r in rides} >= {"wrist 100 N spike F_z (in range)", "drill dropout burst 9 ms"}
    for r in rides:
        assert r.fault is None and r.reached


@pytest.mark.parametrize("burst_ms", [5, 9, 11, 19, 21, 100])
def test_dropout_bursts_both_sides_of_the_10_and_20_ms_deadlines(matrix, burst_ms):
    (r,) = [r for r in matrix if r.scenario.name == f"drill dropout burst {burst_ms} ms"]
    age = r.max_age_s["drill"]
    assert age == pytest.approx(min(burst_ms, 25) * 1e-3, abs=5.5e-3) or burst_ms == 100
    assert (r.fault is not None) == (burst_ms > 20)
    assert (r.stopped_ticks > 0) == (burst_ms > 10)
    assert r.counts["drill"][1] == r.expected_lost["drill"] > 0  # lost samples counted from the seq gaps


@pytest.mark.parametrize("rate", [0.01, 0.05, 0.20])
def test_random_dropouts(model, rate):
    for seed in range(3):
        r = run_scenario(
            Scenario(f"dropouts {rate}", "ride", wrist_drop_rate=rate, drill_drop_rate=rate, duration_s=0.5),
            seed=seed,
            model=model,
        )
        assert r.violations == [] and r.stale_motion == []
        for name in ("wrist", "drill"):
            assert r.counts[name][1] == r.expected_lost[name]
        # a latched fault exactly when some gap exceeded the 20 ms deadline
        assert (r.fault is not None) == (max(r.max_age_s.values()) > 0.020 + 1e-9)
        if r.fault is not None:
            assert r.fault.signal in ("wrist", "drill") and r.fault.limit == 0.020


@pytest.mark.parametrize("kind", ["nan", "+inf", "-inf"])
@pytest.mark.parametrize("sensor", ["wrist", "drill"])
def test_non_finite_in_each_element_of_each_sensor(model, sensor, kind):
    for element in range(6):
        fault = Fault(
            "nan" if kind == "nan" else "inf", T_ON, 0.0, element=element, magnitude=-1.0 if kind == "-inf" else 1.0
        )
        sc = Scenario(
            f"{sensor} {kind} [{element}]",
            "fault",
            0.008,
            onset_s=0.0201,
            duration_s=0.05,
            signal=sensor,
            **{f"{sensor}_faults": (fault,)},
        )
        r = run_scenario(sc, model=model)
        assert r.ok, (sc.name, r.reaction_s)
        assert r.fault.element == element
        v = r.fault.value
        assert (math.isnan(v) and kind == "nan") or v == (math.inf if kind == "+inf" else -math.inf)


@pytest.mark.parametrize("bits", [STATUS_COMMS_ERROR, STATUS_OVERTEMPERATURE])
def test_status_word_errors(model, bits):
    sc = Scenario(
        "wrist status",
        "fault",
        0.008,
        onset_s=0.0201,
        duration_s=0.05,
        signal="wrist",
        wrist_faults=(Fault("status", T_ON, 0.0, status=bits),),
    )
    r = run_scenario(sc, model=model)
    assert r.ok and r.fault.value == bits


def test_saturating_load_stays_latched_until_re_tare(model):
    ticks = []
    sc = Scenario(
        "saturating", "fault", 0.008, onset_s=0.0201, duration_s=0.06, signal="drill", drill_truth_offset=(0, 0, 12.0)
    )
    r = run_scenario(sc, model=model, on_tick=ticks.append)
    assert r.ok and "saturat" in r.fault.reason
    # every tick after the fault: zero velocity, drill disabled, the same fault object
    after = [t for t in ticks if t.fault is not None]
    assert len(after) > 10 and all(t.fault is r.fault and not t.drill_enabled and not np.any(t.dq) for t in after)
