"""The simulated backends' fast paths give the values of their general paths, bit for bit.

A session's simulated sensors measure a sample in one kernel call when no fault
is scheduled and no drop is drawn; the simulated robot hands out readings as
views of a write-once ring; the true operating structure is not queried
without contact. Each is checked here against the path it shortcuts.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from forcectl.errors import InputError
from forcectl.hal import Fault, SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
from forcectl.hal.base import JointState, WrenchSample
from forcectl.sim.truth import true_operating_at


def _samples(sensor, truths, dt):
    """Feed ``truths`` every ``dt`` [s]; the distinct delivered samples as comparable tuples."""
    out = []
    last = None
    for i, w in enumerate(truths):
        s = sensor.set_truth(i * dt, w)
        if s is not None and s is not last:
            last = s
            out.append((s.t, s.seq, s.status, s.wrench.tobytes(), s.sensor, s.frame))
    return out


@pytest.mark.parametrize("cls", [SimulatedWristSensor, SimulatedDrillSensor])
@pytest.mark.parametrize("dt", [5e-3, 1e-3, 7e-3])  # one grid point per call, some calls none, some two
def test_sensor_fast_path_is_the_general_path(cls, dt):
    rng = np.random.default_rng(3)
    truths = [rng.normal(0.0, 4.0, 6) for _ in range(1500)]  # crosses block refills; saturates the drill
    truths[700] = np.full(6, 80.0)  # saturation on both: the latch stays set in both
    fast = cls(seed=11)
    general = cls(seed=11, faults=[Fault("offset", 1e6, 1.0, magnitude=1.0)])  # scheduled, never active
    a, b = _samples(fast, truths, dt), _samples(general, truths, dt)
    assert a == b and len(a) > 200
    assert fast.bias.tobytes() == general.bias.tobytes()
    assert (fast.n_measured, fast.is_saturated) == (general.n_measured, general.is_saturated)
    assert fast.is_saturated  # the latch was reached on the fast path too
    assert fast.latest().wrench.flags.writeable is False


def test_sensor_fast_path_refuses_a_nonfinite_truth_as_the_general_path():
    fast, general = SimulatedWristSensor(seed=2), SimulatedWristSensor(seed=2, faults=[Fault("nan", 1e6, 1.0)])
    for s in (fast, general):
        s.set_truth(0.0, np.ones(6))
        with pytest.raises(InputError, match="wrist.truth"):
            s.set_truth(0.005, np.array([0.0, math.nan, 0.0, 0.0, 0.0, 0.0]))
        s.set_truth(0.010, np.ones(6))
    assert fast.latest().wrench.tobytes() == general.latest().wrench.tobytes()
    assert fast.latest().seq == general.latest().seq == 1


def test_rems_readings_are_snapshots_across_ring_blocks():
    robot = SimulatedREMS(seed=4)
    twin = SimulatedREMS(seed=4)
    robot.command_velocity(np.full(robot.nv, 0.01), 0.0)
    twin.command_velocity(np.full(twin.nv, 0.01), 0.0)
    kept = []
    for _ in range(600):  # more readings than a block of the ring holds
        robot.advance(1e-3)
        twin.advance(1e-3)
        js = robot.read_state()
        kept.append((js, js.q.copy(), js.dq.copy()))
        assert js.q.flags.writeable is False and js.dq.flags.writeable is False
        ref = twin.read_state()  # the same draws: the same reading
        assert js.q.tobytes() == ref.q.tobytes() and js.dq.tobytes() == ref.dq.tobytes()
    for js, q, dq in kept:  # no later reading wrote an earlier one's row
        assert js.q.tobytes() == q.tobytes() and js.dq.tobytes() == dq.tobytes()


def test_copy_false_takes_readonly_arrays_as_they_are_and_refuses_anything_else():
    q = np.arange(3.0)
    q.setflags(write=False)
    js = JointState(1.0, 2, q, q, copy=False)
    assert js.q is q and js.dq is q and (js.t, js.seq) == (1.0, 2)
    writable = np.arange(3.0)
    js = JointState(1.0, 2, writable, [0.0, 1.0, 2.0])  # the default copies
    assert js.q is not writable and js.q.flags.writeable is False and js.dq.flags.writeable is False
    with pytest.raises(InputError, match=r"joint_state\.q.*writeable=True"):
        JointState(1.0, 2, writable, q, copy=False)
    with pytest.raises(InputError, match=r"joint_state\.dq.*list"):
        JointState(1.0, 2, q, [0.0, 1.0, 2.0], copy=False)
    w = np.ones(6)
    ws = WrenchSample("wrist", 0.5, 3, w, "f")
    assert ws.wrench is not w and ws.wrench.flags.writeable is False  # the default copies
    with pytest.raises(InputError, match=r"wrist\.wrench.*writeable=True"):
        WrenchSample("wrist", 0.5, 3, w, "f", copy=False)
    w.setflags(write=False)
    ws = WrenchSample("wrist", 0.5, 3, w, "f", 1, copy=False)
    assert ws.wrench is w and (ws.sensor, ws.t, ws.seq, ws.frame, ws.status) == ("wrist", 0.5, 3, "f", 1)
    as_f32 = np.ones(6, dtype=np.float32)
    as_f32.setflags(write=False)
    with pytest.raises(InputError, match=r"wrist\.wrench.*float32"):
        WrenchSample("wrist", 0.5, 3, as_f32, "f", copy=False)
    bad = np.ones(5)
    bad.setflags(write=False)
    with pytest.raises(InputError, match="wrist.wrench"):
        WrenchSample("wrist", 0.5, 3, bad, "f", copy=False)
    copied = copy.deepcopy(ws)  # copies and pickles go through the copying constructor
    assert (copied.sensor, copied.t, copied.seq, copied.frame, copied.status) == ("wrist", 0.5, 3, "f", 1)
    assert copied.wrench is not w and copied.wrench.tobytes() == w.tobytes() and copied.wrench.flags.writeable is False


def test_true_operating_without_contact_is_none_and_with_contact_the_kernel(sim_setup):
    truth = sim_setup.truth
    fs = truth.fields.kernel_state
    _, rules, critical_first = truth.classifier.kernel_state
    rng = np.random.default_rng(5)
    centre = np.asarray(sim_setup.plan.regions[0].entry)
    n = len(truth.names)
    named = 0
    for _ in range(300):
        p = centre + rng.normal(0.0, 2e-3, 3)
        shares = rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) < 0.5)
        depth = float(rng.uniform(0.0, 5e-4))
        for F in (0.0, truth.C, truth.C * 0.999, math.nan, truth.C * 1.001, 2.0):
            op = true_operating_at(
                fs.values, fs.layout, fs.voxel_from_patient, *p.tolist(), np.empty(n), np.empty(3), truth.r,
                shares, depth, truth.is_bone, truth.half_voxel, float(F), truth.C, rules, critical_first,
            )  # fmt: skip
            expect = truth.names[op] if op >= 0 else ""
            assert truth.operating(p, F, shares, depth) == expect
            if not F > truth.C:
                assert expect == ""
            named += expect != ""
    assert named > 0  # some points are in contact with a structure within its margin


@pytest.fixture(scope="module")
def sim_setup():
    from forcectl.sim import DrillingPlan
    from forcectl.sim.backends import SimulatedSetup
    from forcectl.sim.runner import session_anatomy
    from forcectl.sim.surgeons import surgeon_profile
    from forcectl.twin.phantom import temporal_bone_phantom

    ph = temporal_bone_phantom()
    plan = DrillingPlan.from_anatomy(ph)
    return SimulatedSetup(
        session_anatomy(ph, plan),
        surgeon_profile("novice"),
        plan,
        assist=True,
        seed=0,
        registration_error_rms=0.5e-3,
        burr_radius=1e-3,
        materials=None,
        removal_coefficient=1.5e-3,
        hardness_scale=1.0,
        region_time=12.0,
        backend=None,
        twin_refresh_hz=10.0,
    )
