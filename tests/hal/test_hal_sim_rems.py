import math

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import ConfigError, InputError
from forcectl.hal import SimulatedREMS


@pytest.fixture(scope="module")
def model():
    return RobotModel.rems()


def quiet(model, **kw):
    return SimulatedREMS(model, encoder_noise=0.0, velocity_noise=0.0, **kw)


def test_first_order_lag_matches_analytic_solution(model):
    tau = 0.02
    r = quiet(model, time_constant=tau, command_timeout_s=math.inf)
    u = np.array([0.01, -0.005, 0.002, 0.1, -0.05])
    r.command_velocity(u, 0.0)
    for _ in range(100):
        r.advance(1e-3)
    T = 0.1
    st = r.true_state
    np.testing.assert_allclose(st.dq, u * (1 - math.exp(-T / tau)), rtol=1e-12)
    np.testing.assert_allclose(st.q, u * (T - tau * (1 - math.exp(-T / tau))), rtol=1e-10, atol=1e-15)
    assert r.t == pytest.approx(T)


def test_step_size_independence(model):
    u = np.array([0.01, 0.0, -0.01, 0.2, 0.1])
    a, b = quiet(model), quiet(model)
    a.command_velocity(u, 0.0)
    b.command_velocity(u, 0.0)
    for _ in range(40):
        a.advance(1e-3)
    for _ in range(10):
        b.advance(4e-3)
    np.testing.assert_allclose(a.true_state.q, b.true_state.q, rtol=1e-12)


def test_velocity_and_position_limits_enforced_by_hardware(model):
    r = quiet(model, command_timeout_s=math.inf)
    r.command_velocity(10 * model.velocity_limits, 0.0)
    for _ in range(5000):
        r.advance(1e-3)
        assert np.all(np.abs(r.true_state.dq) <= model.velocity_limits + 1e-15)
        assert np.all(r.true_state.q <= model.q_upper) and np.all(r.true_state.q >= model.q_lower)
    np.testing.assert_allclose(r.true_state.q, model.q_upper)
    np.testing.assert_array_equal(r.true_state.dq, 0.0)
    # moving away from the limit works again
    r.command_velocity(-model.velocity_limits, r.t)
    r.advance(1e-3)
    assert np.all(r.true_state.dq < 0)


def test_watchdog_zeroes_a_stale_command(model):
    r = quiet(model, command_timeout_s=0.02)
    r.command_velocity(0.5 * model.velocity_limits, 0.0)
    for _ in range(20):
        r.advance(1e-3)
    np.testing.assert_allclose(r.commanded_velocity, 0.5 * model.velocity_limits)
    r.advance(1e-3)
    np.testing.assert_array_equal(r.commanded_velocity, 0.0)


def test_encoder_noise_seeded_and_of_configured_size(model):
    r = SimulatedREMS(model, encoder_noise=1e-4, seed=2)
    qs = np.array([r.read_state().q for _ in range(4000)])
    np.testing.assert_allclose(qs.std(axis=0), 1e-4, rtol=0.08)
    r2 = SimulatedREMS(model, encoder_noise=1e-4, seed=2)
    np.testing.assert_array_equal(r2.read_state().q, qs[0])
    np.testing.assert_array_equal(r.true_state.q, model.q_neutral)


def test_construction_validation(model):
    with pytest.raises(ConfigError, match=r"q0\[0\]"):
        SimulatedREMS(model, q0=[1.0, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match="time_constant"):
        SimulatedREMS(model, time_constant=0.0)
    with pytest.raises(InputError, match="q0"):
        SimulatedREMS(model, q0=[0.0, 0.0])
    with pytest.raises(InputError, match="dt"):
        SimulatedREMS(model).advance(-1e-3)


def test_default_model_is_rems():
    r = SimulatedREMS()
    assert r.nv == 5 and r.control_rate_hz == 500.0
    assert r.joint_units == ("m", "m", "m", "rad", "rad")  # x/y/z stages, roll, tilt


def test_advance_into_q_out_is_advance_with_the_true_joints_copied(model):
    """advance(dt, q_out) steps exactly as advance(dt) and writes true_q into the caller's array."""
    a, b = SimulatedREMS(model, seed=3), SimulatedREMS(model, seed=3)
    u = 0.3 * np.asarray(model.velocity_limits)
    q_out = np.full(model.nq, np.nan)
    for k in range(300):  # past the ring's block of 256 rows
        if k % 2 == 0:
            a.command_velocity(u * math.cos(k / 40), a.t)
            b.command_velocity(u * math.cos(k / 40), b.t)
        a.advance(1e-3)
        b.advance(1e-3, q_out)
        np.testing.assert_array_equal(b.true_q, a.true_q)
        np.testing.assert_array_equal(q_out, b.true_q)
        assert q_out.flags.writeable and not b.true_q.flags.writeable
    np.testing.assert_array_equal(b.read_state().q, a.read_state().q)
    with pytest.raises(InputError, match="dt"):
        b.advance(0.0, q_out)


def test_kernel_steps_are_advance_bit_for_bit(model):
    """rems_step on kernel_steps, reported with kernel_stepped: advance's states, ring blocks and watchdog included."""
    from forcectl.hal.sim_rems import rems_step

    a, b = SimulatedREMS(model, seed=1), SimulatedREMS(model, seed=1)
    q = np.empty(model.nq)
    dt = 1e-3
    for k in range(700):  # past two ring blocks (256 rows), with gaps longer than the watchdog's timeout
        if k % 2 == 0 and k % 200 < 120:
            dq = np.full(model.nv, 0.05 * math.sin(k / 30.0))
            a.command_velocity(dq, a.t)
            b.command_velocity(dq, b.t)
        if k == 400:
            a.stop()
            b.stop()
        n = 1 + k % 3
        for _ in range(n):
            a.advance(dt)
        X, row, u, lim, tau, stopped, t, cmd_t, timeout = b.kernel_steps(dt, n)
        for m in range(n):
            rems_step(X, row + m, u, lim, dt, tau, stopped, t, cmd_t, timeout, q)
            t += dt
        b.kernel_stepped(dt, n)
        assert a.t == b.t
        assert a.true_q.tolist() == b.true_q.tolist() == q.tolist()
        assert a.true_state.dq.tolist() == b.true_state.dq.tolist()
        assert a.commanded_velocity.tolist() == b.commanded_velocity.tolist()
    assert a.read_state().q.tolist() == b.read_state().q.tolist()  # the same ring and the same noise
    with pytest.raises(InputError, match="dt"):
        b.kernel_steps(0.0, 1)
