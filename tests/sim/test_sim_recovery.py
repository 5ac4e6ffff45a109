"""A simulated session no longer stays stuck in a force fault: the surgeon withdraws, then resets."""

import dataclasses

import numpy as np
import pytest

from forcectl.io.recording import read_recording
from forcectl.sim import DrillingPlan, run_session
from forcectl.sim.surgeons import PROFILES
from forcectl.twin.phantom import temporal_bone_phantom

# a surgeon who pushes fast and never backs off: drives the burr past the 5 N hard limit within about 1 s
BRUTE = dataclasses.replace(PROFILES["novice"], feed_speed=25e-3, free_speed=25e-3, force_bound=8.0, backoff=0.0)


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    phantom = temporal_bone_phantom()
    plan = DrillingPlan.from_anatomy(phantom)
    d = tmp_path_factory.mktemp("recovery")
    out = {}
    for recovery in (True, False):
        path = d / f"{recovery}.mcap"
        res = run_session(
            phantom, BRUTE, False, seed=1, duration=2.0, plan=plan, progress=False, recovery=recovery, recording=path
        )
        out[recovery] = (res, read_recording(path))
    return out


def test_without_recovery_the_loaded_burr_stays_trapped(sessions):
    res, rec = sessions[False]
    assert res.faults == 1 and res.recovery_ticks == 0
    assert rec.ticks["fault"].iloc[-1].startswith("F_T")  # still faulted at the end
    assert "reset_refused" in set(rec.events["kind"])


def test_with_recovery_the_surgeon_withdraws_and_resets(sessions):
    res, rec = sessions[True]
    kept, _ = sessions[False]
    assert res.recovery_ticks > 0 and res.fault_ticks < kept.fault_ticks
    kinds = list(rec.events["kind"])
    assert kinds.index("fault") < kinds.index("recovery") < kinds.index("reset")
    ticks = rec.ticks
    rec_rows = ticks[ticks["recovery"].astype(bool)]
    assert len(rec_rows) == res.recovery_ticks
    assert not rec_rows["drill_on"].astype(bool).any()  # the drill stays off while recovering
    # the tool moves out of the bone (the phantom's approach is patient +z) and the force falls
    z = rec_rows["tip_patient_2"].to_numpy()
    assert z[-1] > z[0]
    first = rec_rows.index[0]
    assert ticks.loc[first:, "force_norm"].min() < 0.3


def test_recovery_commands_respect_the_recovery_speed_cap(sessions):
    from forcectl.admittance import RobotModel

    model = RobotModel.rems()
    _, rec = sessions[True]
    rows = rec.ticks[rec.ticks["recovery"].astype(bool)]
    q = rows[[f"q_{i}" for i in range(model.nq)]].to_numpy()
    dq = rows[[f"dq_{i}" for i in range(model.nv)]].to_numpy()
    speed = [float(np.linalg.norm(model.jacobian(qk)[:3] @ dk)) for qk, dk in zip(q, dq, strict=True)]
    assert 0 < max(speed) <= 2e-3 * (1 + 1e-6)  # the commanded tool-tip speed, at the measured joints


@pytest.mark.slow
def test_a_burr_wedged_sideways_on_a_drawn_anatomy_is_withdrawn_and_reset(tmp_path):
    """A stuck session of the ten-anatomy study, re-simulated as the study ran it (drawn anatomy 1, erratic, seed 1).

    Its fault at 48.4 s left the burr loaded mostly sideways; the surgeon's pull along
    the approach was perpendicular to the tissue force, the recovery law admitted
    nothing and every reset was refused until the end (11.6 s stopped). Pulling
    between the approach and the felt force withdraws the burr and the reset succeeds.
    """
    from forcectl.twin.family import drawn_anatomy

    path = tmp_path / "erratic-with-s001.mcap"
    res = run_session(
        drawn_anatomy(1), "erratic", True, 1, 60.0, deep_share=0.5, fixtures=False, progress=False, recording=path
    )
    ev = read_recording(path).events
    faults = ev[ev["kind"] == "fault"]["t"].to_numpy()
    resets = ev[ev["kind"] == "reset"]["t"].to_numpy()
    assert faults.size and faults[-1] == pytest.approx(48.43, abs=0.05)
    assert resets.size and resets[-1] > faults[-1]  # the last fault was cleared before the end
    assert res.recovery_ticks > 0
    assert not read_recording(path).ticks["fault"].iloc[-1]  # not stopped at the end
