"""The simulated surgeon's withdrawal after a force fault pulls away from the felt load, not only along the approach.

The stuck sessions of the ten-anatomy study: a burr wedged sideways against bone
(|F_T| about 8.4 N, mostly lateral) while the surgeon pulled along the plan's
approach; the recovery law, which moves only along the tissue force, refused that
pull, so the force never fell and every reset was refused.
"""

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.errors import InputError
from forcectl.safety.recovery import RecoveryMode
from forcectl.sim import DrillingPlan
from forcectl.sim.surgeons import PROFILES, WITHDRAWAL_FORCE_N, SimulatedSurgeon
from forcectl.twin.phantom import temporal_bone_phantom

# the tissue force of anatomy 1's erratic session (seed 1) after its fault at 48.4 s, [N]
SIDEWAYS = np.array([-1.70, 8.25, -0.33])


@pytest.fixture(scope="module")
def surgeon():
    plan = DrillingPlan.from_anatomy(temporal_bone_phantom())
    return SimulatedSurgeon(PROFILES["erratic"], plan, np.random.default_rng(0))


@pytest.fixture(scope="module")
def J():
    model = RobotModel.rems()
    return model.jacobian(model.q_neutral)


def test_the_pull_goes_between_the_approach_and_the_felt_force(surgeon):
    a = surgeon.plan.approach
    w = surgeon.withdrawal_wrench(SIDEWAYS)
    assert not np.any(w[3:])  # no torque
    assert np.linalg.norm(w[:3]) == pytest.approx(WITHDRAWAL_FORCE_N)
    n = SIDEWAYS / np.linalg.norm(SIDEWAYS)
    d = w[:3] / WITHDRAWAL_FORCE_N
    assert float(d @ a) == pytest.approx(float(d @ n))  # the bisector: equal angles to both
    assert float(d @ n) > 0.69  # pulls out of the wall: cos(46 deg), the force 92 deg from the approach
    # no felt force, or one straight against the approach: along the approach alone
    for felt in (None, np.zeros(3), -3.0 * a):
        assert np.allclose(surgeon.withdrawal_wrench(felt)[:3], WITHDRAWAL_FORCE_N * a)
    with pytest.raises(InputError, match="felt_force"):
        surgeon.withdrawal_wrench([0.0, np.nan, 1.0])


def test_a_sideways_wedged_burr_refused_the_axial_pull_and_admits_the_surgeons_withdrawal(surgeon, J):
    """Patient axes taken as the base axes (identity registration) for the law's inputs."""
    mode = RecoveryMode()
    n = SIDEWAYS / np.linalg.norm(SIDEWAYS)
    old = mode.command(J, surgeon.withdrawal_wrench(), SIDEWAYS)  # the pull along the approach alone
    assert old.refused == "the hand pushes into the tissue" and not np.any(old.dq)
    new = mode.command(J, surgeon.withdrawal_wrench(SIDEWAYS), SIDEWAYS)
    assert new.refused == "" and np.any(new.dq)
    v = new.v_tip
    assert float(v @ n) > 0.0  # out of the tissue
    assert np.linalg.norm(v - (v @ n) * n) < 1e-3 * np.linalg.norm(v)  # along the force only
    assert np.linalg.norm(v) <= mode.params.speed_limit * (1 + 1e-9)  # the speed cap holds
    # the law still refuses a push into the tissue and a withdrawal towards a critical structure
    into = mode.command(J, -surgeon.withdrawal_wrench(SIDEWAYS), SIDEWAYS)
    assert into.refused and not np.any(into.dq)
    towards = mode.command(J, surgeon.withdrawal_wrench(SIDEWAYS), SIDEWAYS, critical_normal=-n)
    assert "critical" in towards.refused and not np.any(towards.dq)
