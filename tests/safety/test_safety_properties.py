"""Hypothesis properties of the safety layer over random input sequences."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcectl.admittance import RobotModel
from forcectl.safety import CommandLimiter, SafetyParams, SafetySupervisor, SensorReading

DT = 0.002
MODEL = RobotModel.rems()
LO, HI, V = np.asarray(MODEL.q_lower), np.asarray(MODEL.q_upper), np.asarray(MODEL.velocity_limits)
G = np.array([0.005] * 3 + [0.1] * 3)
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

force = st.one_of(st.floats(-3.0, 3.0), st.floats(-200.0, 200.0))
wrench = st.lists(force, min_size=6, max_size=6)
tissue = st.lists(st.one_of(st.floats(-1.0, 1.0), st.floats(-200.0, 200.0)), min_size=3, max_size=3)
unit = st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5)
tick = st.tuples(wrench, tissue, st.floats(0.3, 1.7), st.integers(0, 9), unit)


def supervisor(**kw):
    p = SafetyParams(**kw)
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p, sensors=("wrist",))
    sup.mark_tared("wrist")
    return sup


def run_ticks(sup, q0, ticks, integrate=True):
    """Drive the supervisor; yield (q, dq_prev, out) per tick. New wrist samples arrive with random gaps."""
    q = np.array(q0)
    sup.engage(0.0, q)
    seq, sample_t = 0, 0.0
    prev = np.zeros(5)
    for k, (fh, ft, sigma, gap, qfrac) in enumerate(ticks):
        t = k * DT
        if gap < 6 or k == 0:  # mostly fresh; sometimes the sensor goes quiet (random sample ages)
            seq += 1
            sample_t = t
        if not integrate:
            q = LO + np.asarray(qfrac) * (HI - LO)
        chk = sup.check(t, q, fh, ft, samples=[SensorReading("wrist", seq, sample_t)])
        J = MODEL.jacobian(q)
        if chk.proceed:
            dq_des = np.linalg.lstsq(J, sigma * G * np.asarray(fh), rcond=None)[0]
            out = sup.finish(dq_des, J, sigma=sigma)
        else:
            out = sup.finish(None, J)
        yield q, prev, J, out
        prev = np.array(out.dq)
        if integrate:
            q = q + out.dq * DT


@SETTINGS
@given(q0=unit, ticks=st.lists(tick, min_size=20, max_size=120))
def test_closed_loop_every_tick_within_every_limit(q0, ticks):
    sup = supervisor()
    lim = sup.limiter
    step = lim.limits.max_step()
    q_start = LO + 0.9 * np.asarray(q0) * (HI - LO) + 0.05 * (HI - LO)
    prev_stopped = True
    for q, prev, J, out in run_ticks(sup, q_start, ticks):
        assert np.all(np.abs(out.dq) <= V * (1 + 1e-12)), "velocity cap"
        assert np.linalg.norm(J[:3] @ out.dq) <= 0.05 * (1 + 1e-9), "tool-tip speed cap"
        lo, hi = lim.hard_window(q)
        assert np.all(out.dq <= hi + 1e-15) and np.all(out.dq >= lo - 1e-15), "braking"
        assert np.all(q + out.dq * DT <= HI + 1e-12) and np.all(q + out.dq * DT >= LO - 1e-12), "never crosses a limit"
        if not out.stopped and not prev_stopped:
            assert np.all(np.abs(out.dq - prev) <= step * (1 + 1e-9)), "acceleration limit"
            assert not out.limits.acceleration_relaxed
        if out.stopped:
            assert not np.any(out.dq)  # the default stop is immediate
        prev_stopped = out.stopped


@SETTINGS
@given(ticks=st.lists(tick, min_size=10, max_size=60))
def test_random_joint_states_caps_and_braking_hold_and_acceleration_unless_flagged(ticks):
    sup = supervisor()
    lim = sup.limiter
    step = lim.limits.max_step()
    prev_stopped = True
    for q, prev, J, out in run_ticks(sup, np.zeros(5), ticks, integrate=False):
        assert np.all(np.abs(out.dq) <= V * (1 + 1e-12))
        assert np.linalg.norm(J[:3] @ out.dq) <= 0.05 * (1 + 1e-9)
        lo, hi = lim.hard_window(q)
        assert np.all(out.dq <= hi + 1e-15) and np.all(out.dq >= lo - 1e-15)
        if not out.stopped and not prev_stopped:
            within = bool(np.all(np.abs(out.dq - prev) <= step * (1 + 1e-9)))
            if out.limits.acceleration_relaxed:
                # relaxed only when the braking window missed the acceleration window, or the tool-tip cap did
                a_lo, a_hi = prev - step, prev + step
                assert np.any((hi < a_lo) | (lo > a_hi)) or out.limits.cartesian_scaled
            else:
                assert within, "acceleration limit (not flagged as relaxed)"
        prev_stopped = out.stopped


@SETTINGS
@given(
    q=unit,
    prev=st.lists(st.floats(-1.0, 1.0), min_size=5, max_size=5),
    frac=st.lists(st.floats(-1.0, 1.0), min_size=5, max_size=5),
)
def test_pass_through_a_command_inside_every_limit_is_unchanged(q, prev, frac):
    p = SafetyParams()
    lim = CommandLimiter(p.resolve(V, LO, HI, DT))
    qv = LO + (0.2 + 0.6 * np.asarray(q)) * (HI - LO)  # away from the braking zone
    J = MODEL.jacobian(qv)[:3]
    prev = 0.3 * np.asarray(prev) * V
    dq = prev + 0.999 * np.asarray(frac) * lim.limits.max_step()
    lo, hi = lim.window(qv, prev)
    if np.linalg.norm(J @ dq) > 0.05 or np.any(dq < lo) or np.any(dq > hi):
        return  # not inside every limit
    out, rep = lim.limit(dq, qv, prev, J)
    assert rep.unchanged and np.array_equal(out, dq)


@pytest.mark.parametrize("joint", range(5))
def test_full_force_towards_each_limit_with_the_real_kinematics(joint):
    sup = supervisor()
    q = np.asarray(MODEL.q_neutral, dtype=float).copy()
    sup.engage(0.0, q)
    push = np.zeros(5)
    push[joint] = 10.0
    for k in range(3000):
        sup.check(k * DT, q, np.zeros(6), np.zeros(3))
        out = sup.finish(push, MODEL.jacobian(q))
        q = q + out.dq * DT
        assert q[joint] <= HI[joint]
    assert HI[joint] - q[joint] < 1e-3
