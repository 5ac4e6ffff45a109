"""The physics step's one compiled call (sim/physics.py): the same hand and world as their validated methods."""

import copy

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.sim import DrillingPlan
from forcectl.sim.backends import SimulatedSetup
from forcectl.sim.physics import PHYSICS_BAD_Q, PHYSICS_HAND, PHYSICS_OK, PHYSICS_WORLD, physics_kernel
from forcectl.sim.surgeon_kernel import HandStatus
from forcectl.sim.surgeons import surgeon_profile
from forcectl.sim.world_state import BAD_DT, STEP_OK
from forcectl.twin.phantom import temporal_bone_phantom


def _setup(profile: str, seed: int) -> SimulatedSetup:
    phantom = temporal_bone_phantom()
    return SimulatedSetup(
        phantom,
        surgeon_profile(profile),
        DrillingPlan.from_anatomy(phantom),
        assist=True,
        seed=seed,
        registration_error_rms=0.0,
        burr_radius=1e-3,
        materials=None,
        removal_coefficient=1.5e-3,
        hardness_scale=1.0,
        region_time=1.0,
        backend=None,
        twin_refresh_hz=10.0,
    )


@pytest.fixture(scope="module")
def erratic_setup():
    return _setup("erratic", 3)


def _kernel_args(s: SimulatedSetup, q, t: float, dt: float):
    noise, ni = s.hand.kernel_noise
    return (
        q,
        *s._tip_args,
        *s.hand.kernel_state,
        noise,
        ni,
        t,
        dt,
        s.felt,
        np.zeros(6),
        False,
        np.zeros(6),
        s.world.kernel_state,
        True,
        np.zeros(6 + len(s.world.table)),
        s.R_bp,
        np.zeros(3),
        np.zeros(6),
    )


def test_the_hand_steps_as_its_validated_method_draws_included(erratic_setup):
    """3000 steps of an erratic surgeon (erratic moves and new noise blocks are drawn): the same wrench as hand_wrench."""
    s = erratic_setup
    ref = copy.deepcopy(s.hand)  # the same state and the same generator
    erratic_starts = 0
    for k in range(1, 3001):
        t = k * 1e-3
        felt = s.felt
        before = ref.erratic_until
        s.physics_step(t, 1e-3)
        h = ref.hand_wrench(t, s.p_pat, s.v_pat, felt)
        assert s.F_H_b.tolist() == h.tolist()  # the phantom's axes are the base's (aligned)
        assert s.hand.region == ref.region
        assert s.hand.kernel_noise[1] == ref.kernel_noise[1]
        erratic_starts += ref.erratic_until != before
    assert erratic_starts >= 1  # the erratic draw was asked for and taken
    assert ref.kernel_noise[1] < 3000  # the noise was drawn anew (blocks of 1024)
    assert s.hand.last_step_time == ref.last_step_time
    assert s.hand.erratic_until == ref.erratic_until


def test_stages_not_taken_change_nothing_and_say_which():
    """Non-finite joints stop before the tip; a refused world step leaves the world's state as it was."""
    s = _setup("novice", 4)
    for k in range(1, 11):  # past the first drift draw
        s.physics_step(k * 1e-3, 1e-3)
    q = np.array(s._q)
    p_pat = s.p_pat.copy()
    stage, _, _, _, res = physics_kernel(*_kernel_args(s, np.full_like(q, np.nan), 0.011, 1e-3))
    assert stage == PHYSICS_BAD_Q and res[0] == STEP_OK
    assert np.array_equal(s.p_pat, p_pat)
    state = s.world.kernel_state.copy()
    stage, status, _, _, res = physics_kernel(*_kernel_args(s, q, 0.011, 0.0))
    assert stage == PHYSICS_WORLD and status == HandStatus.OK and res[0] == BAD_DT
    assert np.array_equal(s.world.kernel_state, state)
    stage, status, _, _, _ = physics_kernel(*_kernel_args(s, q, 0.0005, 1e-3))  # before the hand's last step
    assert stage == PHYSICS_HAND and status == HandStatus.BACKWARDS
    assert np.array_equal(s.world.kernel_state, state)
    stage, _, _, _, res = physics_kernel(*_kernel_args(s, q, 0.012, 1e-3))
    assert stage == PHYSICS_OK and res[0] == STEP_OK


def test_a_refused_hand_step_raises_its_error_through_the_setup():
    """Time going backwards reaches the surgeon's validated method, which names the time."""
    s = _setup("novice", 5)
    s.physics_step(2e-3, 1e-3)
    s.robot.advance(1e-3)  # the robot's own clock runs on; the hand is asked for an earlier time
    with pytest.raises(ConfigError, match="backwards"):
        s.physics_step(1e-3, 1e-3)


def _step_by_step(s: SimulatedSetup, k_end: int, next_sensor: float, period: float) -> float:
    """The physics as the runner made it before physics_steps: one physics_step per step, sense when due."""
    for k in range(1, k_end + 1):
        t = k * 1e-3
        s.physics_step(t, 1e-3)
        if t >= next_sensor - 1e-9:
            s.sense(t)
            next_sensor += period
        if k % 2 == 0 and k % 400 < 300:  # commands at 500 Hz, with gaps past the watchdog's timeout
            s.robot.command_velocity(np.full(s.robot.nv, 0.02 * np.sin(k / 50.0)), t)
    return next_sensor


def _by_periods(s: SimulatedSetup, k_end: int, next_sensor: float, period: float) -> tuple[float, int]:
    """The same steps through physics_steps, one call per control period (the sensors fed after it)."""
    k = calls = 0
    while k < k_end:
        k_tick = min(k_end, k - k % 2 + 2)
        while k < k_tick:
            k, next_sensor, sensor_t = s.physics_steps(0.0, k, k_tick, 1e-3, next_sensor, period)
            calls += 1
            if sensor_t is not None:
                s.feed_sensors(sensor_t)
        if k % 2 == 0 and k % 400 < 300:
            s.robot.command_velocity(np.full(s.robot.nv, 0.02 * np.sin(k / 50.0)), k * 1e-3)
    return next_sensor, calls


@pytest.mark.parametrize(("profile", "period"), [("erratic", 5e-3), ("novice", 5e-3), ("novice", 1e-3)])
def test_physics_steps_are_the_steps_one_by_one(profile, period):
    """3001 steps with draws, watchdog stops and sensor samples: the same robot, hand, world and sensors, bit for bit.

    At 1 kHz samples, two fall due in each control period's call: it stops after the first.
    """
    a, b = _setup(profile, 6), _setup(profile, 6)
    for s in (a, b):
        s.tip_step()
    na = _step_by_step(a, 3001, 0.0, period)
    nb, calls = _by_periods(b, 3001, 0.0, period)
    assert na == nb
    if period > 2e-3:  # the steps of a control period share one call, sensor samples included
        assert calls < 3001 * 0.52
    else:
        assert calls >= 3000
    assert a.robot.t == b.robot.t and np.array_equal(a.robot.true_q, b.robot.true_q)
    assert np.array_equal(a.robot.true_state.dq, b.robot.true_state.dq)
    for name in ("p_b", "R_b", "p_pat", "v_pat", "F_T_b", "F_H_b"):
        assert getattr(a, name).tolist() == getattr(b, name).tolist(), name
    assert np.array_equal(a.world.kernel_state, b.world.kernel_state)
    assert a.felt == b.felt and a.hand.region == b.hand.region
    assert a.hand.kernel_noise[1] == b.hand.kernel_noise[1] and a.hand.last_step_time == b.hand.last_step_time
    ca, cb = a.contact, b.contact
    assert (ca.t, ca.normal_force, ca.depth, ca.material) == (cb.t, cb.normal_force, cb.depth, cb.material)
    assert ca.force.tolist() == cb.force.tolist() and ca.structure_forces.tolist() == cb.structure_forces.tolist()
    for sa, sb in ((a.wrist, b.wrist), (a.drill, b.drill)):
        assert sa.n_measured == sb.n_measured
        assert sa.latest().seq == sb.latest().seq and sa.latest().wrench.tolist() == sb.latest().wrench.tolist()
    assert a.world.injury_counts.tolist() == b.world.injury_counts.tolist()
