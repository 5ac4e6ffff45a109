import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import forcectl.hal as hal
import forcectl.hal.base as base
from forcectl.admittance import RobotModel
from forcectl.errors import ConfigError, InputError
from forcectl.hal import Clock, JointState, SimClock, SimulatedREMS, WallClock, WrenchSample
from forcectl.hal.base import STATUS_COMMS_ERROR, STATUS_ERROR_MASK, STATUS_OK, STATUS_SATURATED, status_names

MODEL = RobotModel.rems()


def test_all_names_resolve():
    for name in hal.__all__:
        assert getattr(hal, name) is not None, name


def test_status_bits_are_distinct_and_named():
    bits = [base.STATUS_SATURATED, base.STATUS_GAUGE_ERROR, base.STATUS_COMMS_ERROR, base.STATUS_OVERTEMPERATURE]
    bits += [base.STATUS_SUPPLY_ERROR, base.STATUS_STUCK]
    assert len(set(bits)) == len(bits) and all(b & (b - 1) == 0 for b in bits)
    assert STATUS_ERROR_MASK == sum(bits)
    assert status_names(STATUS_OK) == ()
    assert status_names(STATUS_SATURATED | STATUS_COMMS_ERROR) == ("SATURATED", "COMMS_ERROR")
    assert status_names(1 << 10) == ("BIT10",)


def test_sim_clock():
    c = SimClock(1.0)
    assert isinstance(c, Clock) and isinstance(WallClock(), Clock)
    assert c.advance(0.5) == 1.5 and c.now() == 1.5
    c.set(2.0)
    assert c.now() == 2.0
    with pytest.raises(ConfigError, match="dt"):
        c.advance(-1e-3)
    with pytest.raises(ConfigError, match="t"):
        c.set(1.0)
    with pytest.raises(ConfigError, match="dt"):
        c.advance(math.nan)


def test_wall_clock_is_monotonic():
    c = WallClock()
    a, b = c.now(), c.now()
    assert b >= a


def test_samples_are_immutable_copies():
    src = np.ones(6)
    s = WrenchSample("wrist", 0.0, 0, src, "wrist_sensor")
    src[0] = 5.0
    assert s.wrench[0] == 1.0
    with pytest.raises(ValueError):
        s.wrench[1] = 2.0
    with pytest.raises(AttributeError):
        s.seq = 3  # type: ignore[misc]
    np.testing.assert_array_equal(s.force, 1.0)
    assert s.ok and not WrenchSample("w", 0.0, 0, [math.nan, 0, 0, 0, 0, 0], "f").ok
    assert not WrenchSample("w", 0.0, 0, np.zeros(6), "f", STATUS_SATURATED).ok
    with pytest.raises(InputError, match=r"wrist\.wrench"):
        WrenchSample("wrist", 0.0, 0, np.zeros(5), "f")
    js = JointState(0.0, 1, [0.0, 1.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        js.q[0] = 1.0


def test_samples_are_built_by_their_constructors_also_when_copied():
    """One path: the constructor copies into read-only arrays; copies and pickles go through it."""
    import copy
    import pickle

    q = np.array([0.1, 0.2])
    js = JointState(0.5, 7, q, [0.0, 0.0])
    q[0] = 9.0  # the caller's array is not the state's
    assert js.q[0] == 0.1 and not hasattr(JointState, "unchecked") and not hasattr(WrenchSample, "unchecked")
    w = np.arange(6.0)
    s = WrenchSample("wrist", 0.5, 3, w, "tip", STATUS_SATURATED)
    w[0] = 9.0
    assert s.wrench[0] == 0.0
    for twin in (copy.copy(js), copy.deepcopy(js), pickle.loads(pickle.dumps(js))):
        assert type(twin) is JointState and (twin.t, twin.seq) == (0.5, 7)
        np.testing.assert_array_equal(twin.q, js.q)
        assert not twin.q.flags.writeable and not twin.dq.flags.writeable
    for twin in (copy.copy(s), copy.deepcopy(s), pickle.loads(pickle.dumps(s))):
        assert (twin.sensor, twin.t, twin.seq, twin.frame, twin.status) == ("wrist", 0.5, 3, "tip", STATUS_SATURATED)
        np.testing.assert_array_equal(twin.wrench, s.wrench)
        assert not twin.wrench.flags.writeable


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=5, max_size=5),
        min_size=1,
        max_size=30,
    )
)
def test_hardware_limits_hold_for_any_command_sequence(commands):
    """Whatever is commanded (huge, NaN, Inf), the simulated hardware never leaves its limits."""
    r = SimulatedREMS(MODEL, encoder_noise=0.0, velocity_noise=0.0)
    t = 0.0
    for dq in commands:
        try:
            r.command_velocity(dq, t)
        except InputError as exc:
            assert exc.signal == "dq" and not math.isfinite(dq[exc.element])
            assert r.is_stopped
            r.release()
        for _ in range(20):
            r.advance(1e-3)
            t += 1e-3
            s = r.true_state
            assert np.all(s.q >= MODEL.q_lower) and np.all(s.q <= MODEL.q_upper)
            assert np.all(np.abs(s.dq) <= MODEL.velocity_limits)
