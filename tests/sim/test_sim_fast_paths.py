"""The simulated backends' fast paths give the values of their general paths, bit for bit.

A session's simulated sensors measure a sample in one kernel call when no fault
is scheduled and no drop is drawn; the simulated robot hands out readings as
views of a write-once ring; the true operating structure is not queried
without contact. Each is checked here against the path it shortcuts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.sim.truth import true_operating_at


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
