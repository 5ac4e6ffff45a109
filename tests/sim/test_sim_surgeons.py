"""Simulated surgeons: bounded hand force, tremor band, compensation against slowing, back-off."""

import dataclasses

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, InputError
from forcectl.sim.plan import DrillingPlan, PlanRegion
from forcectl.sim.surgeons import PROFILES, SimulatedSurgeon, SurgeonProfile, surgeon_profile
from forcectl.twin.phantom import temporal_bone_phantom

G = 0.005  # admittance gain [m/(s*N)]


def line_plan(depth=0.05):
    """One region: entry at the origin, a single far waypoint straight down (-z)."""
    wps = np.array([[0.0, 0.0, -depth], [0.0, 0.0, -depth - 1e-3]])
    region = PlanRegion("cortical_bone", False, np.zeros(3), wps, 1, depth)
    return DrillingPlan((region,), np.array([0.0, 0.0, 1.0]))


def quiet(profile, **kw):
    return dataclasses.replace(profile, tremor_amplitude=0.0, drift_amplitude=0.0, **kw)


def closed_loop(surgeon, sigma, felt, seconds=4.0, dt=1e-3):
    """Ideal admittance robot v = sigma*G*F_H; returns the time series of |F_H| and speed."""
    p = np.zeros(3)
    v = np.zeros(3)
    F, V = [], []
    for k in range(int(seconds / dt)):
        w = surgeon.hand_wrench(k * dt, p, v, felt)
        v = sigma * G * w[:3]
        p = p + v * dt
        F.append(np.linalg.norm(w[:3]))
        V.append(np.linalg.norm(v))
    return np.array(F), np.array(V)


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_hand_force_is_bounded(name):
    prof = PROFILES[name]
    rng = np.random.default_rng(1)
    s = SimulatedSurgeon(prof, line_plan(), np.random.default_rng(2))
    for k in range(3000):
        p = rng.normal(0, 0.01, 3)
        v = rng.normal(0, 0.05, 3)
        w = s.hand_wrench(k * 1e-3, p, v, rng.uniform(0, 5))
        assert np.linalg.norm(w[:3]) <= prof.force_bound + 1e-12
        assert np.all(w[3:] == 0.0)


def test_tremor_is_in_the_physiological_band_with_the_profile_rms():
    prof = dataclasses.replace(PROFILES["novice"], drift_amplitude=0.0, tremor_amplitude=0.1)
    still = dataclasses.replace(prof, tremor_amplitude=0.0)
    # the tool held at the plan's only point: the spring-damper part is zero, the force is tremor only
    hold = DrillingPlan(
        (PlanRegion("cortical_bone", False, np.zeros(3), np.zeros((2, 3)), 1, 0.0),), np.array([0, 0, 1.0])
    )
    a = SimulatedSurgeon(prof, hold, np.random.default_rng(5))
    b = SimulatedSurgeon(still, hold, np.random.default_rng(5))
    dt, n = 1e-3, 8192
    p = np.zeros(3)
    diff = np.array(
        [
            a.hand_wrench(k * dt, p, np.zeros(3), 0.0)[:3] - b.hand_wrench(k * dt, p, np.zeros(3), 0.0)[:3]
            for k in range(n)
        ]
    )
    freqs = np.fft.rfftfreq(n, dt)
    for axis in range(3):
        spec = np.abs(np.fft.rfft(diff[:, axis])) ** 2
        band = (freqs >= 8.0) & (freqs <= 12.0)
        assert spec[band].sum() > 0.95 * spec.sum()
        assert np.sqrt(np.mean(diff[:, axis] ** 2)) == pytest.approx(0.1, rel=0.25)


def test_surgeon_pushes_harder_when_the_robot_slows_down_up_to_the_bound():
    # the hand without the resistance cue (resistance_weight 0): the lag alone sets the push
    prof = quiet(PROFILES["novice"], feed_speed=3e-3, force_bound=3.0, resistance_weight=0.0)
    felt = 0.5  # in contact, below the comfort force: no back-off
    F1, V1 = closed_loop(SimulatedSurgeon(prof, line_plan(), np.random.default_rng(0)), 1.0, felt)
    F3, V3 = closed_loop(SimulatedSurgeon(prof, line_plan(), np.random.default_rng(0)), 0.3, felt)
    f1, f3 = F1[-1000:].mean(), F3[-1000:].mean()
    # steady state: the intended feed speed is kept, so F_H = v_feed / (sigma G) while below the bound
    assert V1[-1000:].mean() == pytest.approx(prof.feed_speed, rel=0.05)
    assert f1 == pytest.approx(prof.feed_speed / (1.0 * G), rel=0.05)
    assert f3 > 2.0 * f1
    assert f3 <= prof.force_bound + 1e-12
    F01, V01 = closed_loop(SimulatedSurgeon(prof, line_plan(), np.random.default_rng(0)), 0.1, felt)
    assert F01[-1000:].mean() == pytest.approx(prof.force_bound, rel=1e-6)  # saturated
    assert V01[-1000:].mean() == pytest.approx(0.1 * G * prof.force_bound, rel=1e-6)


def test_the_robot_stiffening_is_felt_as_resistance_and_backed_off_from():
    """With sigma = 1 the resistance cue is silent; when the robot stiffens the surgeon backs off instead of pushing on."""
    base = quiet(PROFILES["novice"], feed_speed=3e-3, force_bound=3.0)
    assert base.resistance_weight == 1.0
    felt = 0.5  # the tool's force below the comfort force: only the robot's resistance can cause a back-off
    on = {
        sig: closed_loop(SimulatedSurgeon(base, line_plan(), np.random.default_rng(0)), sig, felt) for sig in (1.0, 0.1)
    }
    deaf = dataclasses.replace(base, resistance_weight=0.0)
    off = {
        sig: closed_loop(SimulatedSurgeon(deaf, line_plan(), np.random.default_rng(0)), sig, felt) for sig in (1.0, 0.1)
    }
    # sigma = 1: the push moves the tool at the familiar admittance, nothing is resisted, the two hands agree
    np.testing.assert_allclose(on[1.0][0][-1000:], off[1.0][0][-1000:], rtol=1e-6)
    assert on[1.0][1][-1000:].mean() == pytest.approx(base.feed_speed, rel=0.05)
    # sigma = 0.1: the deaf hand saturates at the bound; the hand that feels the robot stiffen pushes less
    f_off, f_on = off[0.1][0][-1000:].mean(), on[0.1][0][-1000:].mean()
    v_off, v_on = off[0.1][1][-1000:].mean(), on[0.1][1][-1000:].mean()
    assert f_off == pytest.approx(base.force_bound, rel=1e-6)
    assert f_on < f_off - 0.03 and v_on < v_off
    # steady state of the back-off: speed = feed / (1 + b (R - comfort)) with R = F - v / G the resistance
    resisted = f_on - v_on / G
    assert resisted > base.comfort_force
    assert v_on == pytest.approx(base.feed_speed / (1.0 + base.backoff * (resisted - base.comfort_force)), rel=0.05)
    with pytest.raises(ConfigError, match="resistance_weight"):
        dataclasses.replace(base, resistance_weight=1.5)
    with pytest.raises(ConfigError, match="familiar_admittance"):
        dataclasses.replace(base, familiar_admittance=0.0)


def test_backing_off_on_resistance_attending_more_than_novice():
    speeds = {}
    for name in ("attending", "novice"):
        prof = quiet(PROFILES[name], feed_speed=3e-3)
        _, V_low = closed_loop(SimulatedSurgeon(prof, line_plan(), np.random.default_rng(0)), 1.0, 0.5)
        _, V_high = closed_loop(SimulatedSurgeon(prof, line_plan(), np.random.default_rng(0)), 1.0, 2.5)
        speeds[name] = V_high[-1000:].mean() / V_low[-1000:].mean()
        assert speeds[name] < 1.0
        expected = 1.0 / (1.0 + prof.backoff * (2.5 - prof.comfort_force))
        assert speeds[name] == pytest.approx(expected, rel=0.05)
    assert speeds["attending"] < speeds["novice"]


def test_erratic_moves_arrive_at_the_profile_rate():
    prof = quiet(PROFILES["erratic"])
    s = SimulatedSurgeon(prof, line_plan(1.0), np.random.default_rng(3))
    dt = 1e-2
    events = 0
    was = False
    for k in range(int(200 / dt)):
        s.hand_wrench(k * dt, np.zeros(3), np.zeros(3), 1.0)
        now = k * dt < s.erratic_until
        events += now and not was
        was = now
    expected = prof.erratic_rate * 200
    assert abs(events - expected) < 4 * np.sqrt(expected)


def test_deterministic_from_the_generator():
    def run(seed):
        s = SimulatedSurgeon(PROFILES["erratic"], line_plan(), np.random.default_rng(seed))
        return np.array([s.hand_wrench(k * 1e-3, np.zeros(3), np.zeros(3), 0.0) for k in range(500)])

    assert np.array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


def test_plan_progress_visits_regions_in_order():
    lab = np.zeros((60, 60, 40), dtype=np.int16)
    lab[5:55, 5:55, :30] = 4
    lab[10:50, 28:32, 12:15] = 1  # a "nerve" bar at depth
    lab[40:50, 40:50, 10:12] = 2
    lab[10:20, 10:20, 8:10] = 3
    lab[20:40, 20:40, :20] = np.where(lab[20:40, 20:40, :20] == 4, 5, lab[20:40, 20:40, :20])
    from forcectl.twin.anatomy import Anatomy

    an = Anatomy.from_spacing(
        lab,
        [0.2e-3] * 3,
        StructureTable.default(),
        {"facial_nerve": 1, "tegmen": 2, "sigmoid_sinus": 3, "cortical_bone": 4, "trabecular_bone": 5},
    )
    plan = DrillingPlan.from_anatomy(an)
    s = SimulatedSurgeon(quiet(PROFILES["novice"]), plan, np.random.default_rng(0), region_time=1.0)
    p = plan.regions[0].entry.copy()
    v = np.zeros(3)
    seen = [s.region]
    for k in range(12000):
        w = s.hand_wrench(k * 1e-3, p, v, 0.0)
        v = 1.7 * G * w[:3]
        p = p + v * 1e-3
        if s.region != seen[-1]:
            seen.append(s.region)
    assert seen[: len(plan.regions)] == list(plan.names)


def test_profile_validation_and_lookup():
    with pytest.raises(ConfigError, match="force_bound"):
        dataclasses.replace(PROFILES["novice"], force_bound=0.0)
    with pytest.raises(ConfigError, match="erratic"):
        dataclasses.replace(PROFILES["novice"], erratic_rate=1.0)
    with pytest.raises(ConfigError, match="surgeon"):
        surgeon_profile("resident")
    assert surgeon_profile("attending") is PROFILES["attending"]
    scaled = PROFILES["novice"].scaled(force_bound=1.3)
    assert scaled.force_bound == pytest.approx(1.3 * PROFILES["novice"].force_bound)
    assert isinstance(scaled, SurgeonProfile)
    s = SimulatedSurgeon(PROFILES["novice"], line_plan(), np.random.default_rng(0))
    s.hand_wrench(1.0, np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="backwards"):
        s.hand_wrench(0.5, np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(InputError, match="tip_position"):
        s.hand_wrench(2.0, [0.0, np.inf, 0.0], np.zeros(3), 0.0)


def test_a_refused_hand_step_changes_nothing():
    """Every value is checked before any random draw or state change: a refused call is no call."""
    plan = DrillingPlan.from_anatomy(temporal_bone_phantom())
    a = SimulatedSurgeon(PROFILES["erratic"], plan, np.random.default_rng(3), region_time=0.3)
    b = SimulatedSurgeon(PROFILES["erratic"], plan, np.random.default_rng(3), region_time=0.3)
    p, v = np.array([1e-3, 0.0, 2e-3]), np.full(3, 1e-3)
    bad = (
        ((p[:2], v, 0.5), InputError, "tip_position"),
        (("abc", v, 0.5), InputError, "tip_position"),
        ((p, [0.0, np.nan, 0.0], 0.5), InputError, "tip_velocity"),
        ((np.array([0.0, np.nan, 0.0]), v, 0.5), InputError, "tip_position"),  # float64 (3,): no conversion
        ((p, np.array([np.inf, 0.0, 0.0]), 0.5), InputError, "tip_velocity"),
        ((p, v, np.inf), ConfigError, "felt_force"),
        ((p, v, "0.5"), ConfigError, "felt_force"),
        ((p, v, [0.0, np.nan, 1.0]), InputError, "felt_force"),
    )
    for k in range(1, 2000):
        t = k * 1e-3
        if k % 97 == 0:
            for args, error, name in bad:
                with pytest.raises(error, match=name):
                    a.hand_wrench(t, *args)
            with pytest.raises(ConfigError, match="t"):
                a.hand_wrench(np.nan, p, v, 0.5)
        w = a.hand_wrench(t, p, v, [0.0, -0.5, 0.0])  # a felt vector counts by its magnitude
        assert np.array_equal(w, b.hand_wrench(t, p, v, 0.5))
        assert a.region == b.region
        p = p + w[:3] * 1e-6
    a.region_time = 0.5  # the assignable constants write the record
    assert a.region_time == 0.5 and b.region_time == 0.3
