"""The simulated backends step the world in their own kernel: the same physics as DrillingWorld.step, step for step."""

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from forcectl.sim import DrillingPlan
from forcectl.sim.backends import SimulatedSetup
from forcectl.sim.surgeons import surgeon_profile
from forcectl.twin.phantom import temporal_bone_phantom


@pytest.fixture(scope="module")
def setup_and_twin_world():
    phantom = temporal_bone_phantom()
    plan = DrillingPlan.from_anatomy(phantom)
    s = SimulatedSetup(
        phantom,
        surgeon_profile("novice"),
        plan,
        assist=True,
        seed=1,
        registration_error_rms=0.0,
        burr_radius=1e-3,
        materials=None,
        removal_coefficient=1.5e-3,
        hardness_scale=1.0,
        region_time=12.0,
        backend=None,
        twin_refresh_hz=10.0,
    )
    return s, copy.deepcopy(s.world)


def test_backend_steps_equal_the_worlds_validated_step(setup_and_twin_world):
    """The tool is driven down into the bone; every step's contact, felt force and ground truth match."""
    s, world = setup_and_twin_world
    assert s.contact is None  # before the first step
    n = len(world.table)
    in_contact = eroded = 0
    for k in range(1, 1601):
        t = k * 1e-3
        if k % 2 == 0:  # the robot moves the tip down at 4 mm/s (patient and base z agree on the phantom)
            q = s.robot.read_state().q
            dq = np.linalg.lstsq(s.model.jacobian(q)[:3], [0.0, 0.0, -4e-3], rcond=None)[0]
            s.robot.command_velocity(dq, t)
        s.physics_step(t, 1e-3)
        ref = world.step(t, 1e-3, s.p_pat, s.v_pat, True)
        got = s.contact
        assert got is not None and got.t == ref.t
        for a, b in zip(got, ref, strict=True):
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b)
            else:
                assert a == b
        assert s.felt == ref.normal_force
        row = s.values(SimpleNamespace(force_norm=ref.normal_force))
        assert row[:n] == world.injury_counts.tolist()
        assert row[n] == s.truth.operating(s.p_pat, ref.normal_force, ref.structure_forces, ref.depth)
        in_contact += ref.in_contact
        eroded += ref.removed_volume_m3 > 0
    assert in_contact > 100 and eroded > 50  # the run reached and drilled the bone
    assert np.array_equal(s.world.remaining_fraction(), world.remaining_fraction())
    c = s.contact  # built on request with its own arrays: the next step leaves it as it was
    saved = [x.copy() if isinstance(x, np.ndarray) else x for x in c]
    s.physics_step(1.601, 1e-3)
    assert s.contact.force.tolist() != saved[1].tolist()
    assert all(np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b for a, b in zip(c, saved, strict=True))
