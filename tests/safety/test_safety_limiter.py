import numpy as np
import pytest

from forcectl.safety import CommandLimiter, SafetyParams

DT = 0.002
V = np.array([0.02, 0.02, 0.02, 0.25, 0.25])
LO = np.array([-0.05, -0.05, -0.05, -0.5236, -0.5236])
HI = -LO
# tool-tip linear Jacobian of a REMS-like robot: three stages plus roll/tilt at a 0.15 m lever
J_LIN = np.array([[1.0, 0, 0, 0, -0.15], [0, 1.0, 0, 0.15, 0], [0, 0, 1.0, 0, 0]])


def limiter(**kw):
    return CommandLimiter(SafetyParams(**kw).resolve(V, LO, HI, DT))


def test_pass_through_is_exact():
    lim = limiter()
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(LO * 0.5, HI * 0.5)
        prev = rng.uniform(-V, V) * 0.1
        step = lim.limits.max_step()
        dq = prev + rng.uniform(-1, 1, 5) * step * 0.999
        if np.linalg.norm(J_LIN @ dq) > 0.05:
            continue
        out, rep = lim.limit(dq, q, prev, J_LIN)
        assert rep.unchanged
        assert np.array_equal(out, dq)  # bit for bit


def test_acceleration_window_bounds_a_step_change():
    lim = limiter()
    q = np.zeros(5)
    prev = np.zeros(5)
    out, rep = lim.limit(np.array([1.0, -1.0, 0.5, 3.0, -3.0]), q, prev, J_LIN)
    step = lim.limits.max_step()
    assert np.all(np.abs(out - prev) <= step * (1 + 1e-12))
    assert rep.clipped and not rep.acceleration_relaxed
    # repeated, the command converges to the velocity caps and never exceeds them
    for _ in range(200):
        out, rep = lim.limit(np.array([1.0, -1.0, 0.5, 3.0, -3.0]), q, out, np.zeros((3, 5)))
        assert np.all(np.abs(out) <= V)
    np.testing.assert_allclose(out, [0.02, -0.02, 0.02, 0.25, -0.25])


def test_cartesian_cap_scales_to_exactly_the_cap():
    lim = limiter(acceleration_limits=(100.0,))
    q = np.zeros(5)
    prev = np.array([0.015, 0.015, 0.0, 0.1, -0.1])
    want = np.array([0.02, 0.02, 0.0, 0.25, -0.25])  # 81 mm/s at the tip
    out, rep = lim.limit(want, q, prev, J_LIN)
    assert rep.cartesian_scaled
    speed = np.linalg.norm(J_LIN @ out)
    assert speed <= 0.05 and speed == pytest.approx(0.05, rel=1e-9)
    # on the segment from the anchor (0 here) to the clipped command: direction kept
    np.testing.assert_allclose(out / np.linalg.norm(out), want / np.linalg.norm(want))


def test_cartesian_cap_with_an_anchor_inside_the_window_keeps_acceleration_limit():
    lim = limiter()
    step = lim.limits.max_step()
    prev = np.array([0.02, 0.02, 0.0, 0.0, 0.0])  # 28 mm/s at the tip
    q = np.zeros(5)
    out, rep = lim.limit(np.array([0.02, 0.02, 0.0, 0.25, -0.25]), q, prev, J_LIN)
    assert np.linalg.norm(J_LIN @ out) <= 0.05 + 1e-15
    assert np.all(np.abs(out - prev) <= step * (1 + 1e-12))
    assert not rep.acceleration_relaxed


def test_cartesian_cap_beats_acceleration_when_they_conflict():
    lim = limiter()
    # the previous command is far above the cap (as after a Jacobian jump): the window cannot reach it
    prev = np.array([0.02, 0.02, 0.02, 0.25, -0.25])
    out, rep = lim.limit(prev, np.zeros(5), prev, J_LIN)
    assert rep.acceleration_relaxed
    assert np.linalg.norm(J_LIN @ out) <= 0.05


@pytest.mark.parametrize("joint", range(5))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pushing_at_full_force_towards_a_limit_never_crosses_it(joint, sign):
    lim = limiter()
    q = np.zeros(5)
    dq = np.zeros(5)
    push = np.zeros(5)
    push[joint] = sign * 10.0
    step = lim.limits.max_step()
    for _ in range(5000):
        new, rep = lim.limit(push, q, dq, np.zeros((3, 5)))
        assert not rep.acceleration_relaxed  # the braking curve is always followable
        assert np.all(np.abs(new - dq) <= step * (1 + 1e-9))
        dq = new
        q = q + dq * DT
        assert LO[joint] <= q[joint] <= HI[joint]
    limit = HI[joint] if sign > 0 else LO[joint]
    assert abs(q[joint] - limit) < 1e-4  # it gets there
    assert abs(dq[joint]) < 1e-3


def test_braking_caps_speed_by_distance_to_limit():
    lim = limiter()
    b = lim.limits.braking
    for d in (1e-6, 1e-4, 1e-3, 1e-2):
        q = HI - d
        lo, hi = lim.hard_window(q)
        np.testing.assert_allclose(hi, np.minimum(V, np.minimum(np.sqrt(2 * b * d), d / DT)))
        assert np.all(q + hi * DT <= HI)  # one tick of motion never crosses
        np.testing.assert_allclose(lo, -V)
    lo, hi = lim.hard_window(HI + 0.01)  # beyond the limit: may only move back
    assert np.all(hi == 0) and np.all(lo < 0)


def test_disjoint_windows_position_safety_wins():
    lim = limiter()
    q = HI - 1e-5  # right at the limit
    prev = V.copy()  # still moving towards it at full speed
    lo, hi = lim.window(q, prev)
    assert np.all(lo <= hi)
    out, rep = lim.limit(prev, q, prev, np.zeros((3, 5)))
    assert np.all(q + out * DT <= HI)


def test_stop_is_immediate_by_default_and_ramped_when_configured():
    prev = np.array([0.02, -0.01, 0.0, 0.25, -0.2])
    assert np.array_equal(limiter().stop(prev, np.zeros(5), J_LIN), np.zeros(5))
    lim = limiter(acceleration_limits=(1.0,), stop_deceleration=(2.0,))
    out = lim.stop(prev, np.zeros(5), None)
    # one common factor (the path is kept), the largest with no joint slowing faster than 2 m/s^2 (rad/s^2)
    np.testing.assert_allclose(out, (1 - 2.0 * DT / 0.25) * prev)
    n = 1
    while np.any(out):
        new = lim.stop(out, np.zeros(5), None)  # (prev is above the tool-tip cap: without J, no cap here)
        assert np.all(np.abs(new - out) <= 2.0 * DT * (1 + 1e-12))  # the stop deceleration
        assert np.all(np.abs(new) <= np.abs(out))
        if np.any(new):
            np.testing.assert_allclose(new / np.linalg.norm(new), prev / np.linalg.norm(prev))
        out, n = new, n + 1
    assert n == int(np.ceil(0.25 / (2.0 * DT)))  # max |dq_i| / d_i
    assert np.array_equal(lim.stop(prev, None, None), np.zeros(5))  # unknown state: zero


def test_violations_reports_each_limit():
    lim = limiter()
    q = np.zeros(5)
    assert lim.violations(np.zeros(5), q, np.zeros(5), J_LIN) == []
    assert "velocity" in lim.violations(np.array([0.03, 0, 0, 0, 0]), q, None, None)
    assert "acceleration" in lim.violations(np.array([0.01, 0, 0, 0, 0]), q, np.zeros(5), None)
    assert "cartesian" in lim.violations(np.array([0.02, 0.02, 0, 0.25, -0.25]), q, None, J_LIN)
    assert "braking" in lim.violations(np.array([0.02, 0, 0, 0, 0]), HI - 1e-6, None, None)
