"""The multi-rate runner: one row per control tick, determinism, paired conditions, rate limiter."""

import math
import weakref

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.io.recording import read_recording
from forcectl.sim.plan import DrillingPlan
from forcectl.sim.runner import RateLimiter, placement, run_session
from forcectl.twin.phantom import temporal_bone_phantom


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def plan(phantom):
    return DrillingPlan.from_anatomy(phantom)


@pytest.fixture(scope="module")
def pair(phantom, plan, tmp_path_factory):
    """The same short novice session with and without assistance, and a repeat of the assisted one."""
    d = tmp_path_factory.mktemp("sessions")
    out = {}
    for key, assist in (("with", True), ("without", False), ("with_again", True)):
        path = d / f"{key}.mcap"
        res = run_session(phantom, "novice", assist, seed=7, duration=1.5, recording=path, plan=plan, progress=False)
        out[key] = (res, read_recording(path).ticks)
    return out


def test_one_recorded_row_per_control_tick_at_500_hz(pair):
    res, ticks = pair["with"]
    assert res.n_ticks == len(ticks) == 750
    dt = np.diff(ticks["t"].to_numpy())
    assert np.allclose(dt, 2e-3, atol=1e-9)
    for col in ("q_0", "dq_4", "F_W_5", "F_D_0", "F_H_5", "F_T_2", "force_norm", "sigma", "regime", "operating", "U"):
        assert col in ticks.columns
    for name in ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone"):
        assert f"d_{name}" in ticks.columns and f"injury_{name}" in ticks.columns
    for col in ("contact", "drill_on", "fault", "operating_true"):
        assert col in ticks.columns
    assert np.allclose(ticks["force_norm"], np.linalg.norm(ticks[["F_T_0", "F_T_1", "F_T_2"]].to_numpy(), axis=1))


def test_same_seed_gives_a_bit_identical_session(pair):
    a, b = pair["with"][1], pair["with_again"][1]
    assert a.equals(b)


def test_conditions_differ_only_by_the_controller(pair):
    (rw, tw), (ro, to) = pair["with"], pair["without"]
    assert np.all(to["sigma"] == 1.0)
    assert set(tw["sigma"].round(6)) - {1.0}  # the schedule ran
    assert np.array_equal(rw.registration, ro.registration)
    assert np.array_equal(rw.T_base_from_patient, ro.T_base_from_patient)
    # the first control tick precedes any controller effect: identical measurements and estimates
    first = ["q_0", "q_1", "q_2", "F_W_0", "F_W_2", "F_D_2", "F_H_0", "F_H_2"]
    assert np.array_equal(tw[first].iloc[0].to_numpy(), to[first].iloc[0].to_numpy())
    # afterwards the paths separate only because sigma differs
    assert not np.array_equal(tw["q_2"].to_numpy(), to["q_2"].to_numpy())


def test_session_reaches_the_bone_and_removes_it(pair):
    res, ticks = pair["without"]
    assert res.removed_volume_mm3["cortical_bone"] > 0.0
    assert ticks["contact"].any()
    assert res.faults == 0


def test_placement_puts_the_first_entry_under_the_neutral_tip(plan):
    tip = np.array([0.0, 0.0, 0.25])
    T = placement(plan, tip)
    assert np.allclose(T[:3, :3] @ plan.approach, [0, 0, 1])
    assert np.allclose(T[:3, :3] @ plan.regions[0].entry + T[:3, 3], tip)
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    tilted = DrillingPlan(plan.regions, np.array([0.0, np.sin(0.3), np.cos(0.3)]))
    T2 = placement(tilted, tip)
    assert np.allclose(T2[:3, :3] @ tilted.approach, [0, 0, 1])
    assert np.isclose(np.linalg.det(T2[:3, :3]), 1.0)


def test_run_session_validates_its_arguments(phantom):
    with pytest.raises(ConfigError, match="surgeon"):
        run_session(phantom, "resident", True, duration=0.1)
    with pytest.raises(ConfigError, match="duration"):
        run_session(phantom, "novice", True, duration=-1.0)
    with pytest.raises(ConfigError, match="anatomy"):
        run_session("phantom", "novice", True, duration=0.1)


class FakeClock:
    """A clock whose time moves only when the loop works or sleeps."""

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, dt):
        assert dt >= 0
        self.t += dt


def test_rate_limiter_schedules_from_the_previous_deadline_without_drift():
    clock = FakeClock()
    lim = RateLimiter(1000.0, clock, sleep=clock.sleep)
    starts = []
    for k in range(2000):
        starts.append(lim.wait())
        clock.t += 0.3e-3 + (0.2e-3 if k % 7 == 0 else 0.0)  # work with jitter, always below the period
    st = lim.stats()
    assert st.overruns == 0
    assert np.allclose(np.diff(starts), 1e-3, atol=1e-12)  # every tick exactly on its deadline
    assert st.rate_hz == pytest.approx(1000.0, rel=1e-9)
    assert starts[-1] == pytest.approx(1999e-3, abs=1e-9)


def test_rate_limiter_counts_overruns_and_skips_missed_deadlines():
    clock = FakeClock()
    lim = RateLimiter(100.0, clock, sleep=clock.sleep)
    lim.wait()
    clock.t += 0.035  # a long tick: deadlines at 10, 20, 30 ms missed
    s = lim.wait()
    assert s == pytest.approx(0.035)
    assert lim.stats().overruns == 1
    assert lim.stats().max_lateness_s == pytest.approx(0.025)
    nxt = lim.wait()  # back on the original grid: the 40 ms deadline
    assert nxt == pytest.approx(0.040)
    assert lim.stats().overruns == 1 and lim.stats().n == 3
    assert math.isclose(lim.stats().max_period_s, 0.035)


def test_rate_limiter_rejects_a_bad_rate():
    with pytest.raises(ConfigError, match="rate_hz"):
        RateLimiter(0.0, FakeClock())


def test_operating_true_is_set_only_in_contact_and_names_the_touched_bone(pair):
    _, ticks = pair["without"]
    op = ticks["operating_true"].fillna("").astype(str)
    assert (op[~ticks["contact"].astype(bool)] == "").all()
    touched = op[op != ""]
    assert len(touched) > 0 and set(touched) <= {"cortical_bone", "trabecular_bone"}


def test_latched_fault_is_reset_by_the_operator_once_the_cause_is_gone(phantom, plan):
    import dataclasses

    from forcectl.sim.surgeons import PROFILES

    brute = dataclasses.replace(PROFILES["novice"], feed_speed=25e-3, free_speed=25e-3, force_bound=8.0, backoff=0.0)
    kept = run_session(phantom, brute, False, seed=1, duration=1.5, plan=plan, fault_reset_s=None, progress=False)
    reset = run_session(phantom, brute, False, seed=1, duration=1.5, plan=plan, fault_reset_s=0.1, progress=False)
    assert kept.faults == 1  # latched: stopped until the end
    assert reset.faults >= 1
    assert reset.fault_ticks < kept.fault_ticks


class _StepClock:
    """An injected clock whose every reading advances by ``step`` seconds."""

    def __init__(self, step):
        self.t = 0.0
        self.step = step

    def now(self):
        self.t += self.step
        return self.t


def _realtime(phantom, plan, step):
    return run_session(
        phantom,
        "attending",
        True,
        seed=0,
        duration=0.05,
        plan=plan,
        realtime=True,
        clock=_StepClock(step),
        fault_reset_s=None,
        progress=False,
    )


def test_realtime_mode_feeds_the_deadline_monitor(phantom, plan):
    slow = _realtime(phantom, plan, 5e-3)  # every tick takes longer than 2 periods (4 ms)
    assert slow.tick_stats is not None and slow.tick_stats.overruns > 0
    assert slow.faults == 1  # five misses in a row latched the deadline fault
    assert slow.fault_ticks >= slow.n_ticks - 6
    assert _realtime(phantom, plan, 1e-4).faults == 0


def test_plan_and_true_fields_are_built_once_per_anatomy():
    import gc

    from forcectl.sim import backends as runner  # the per-anatomy cache of the session's derived data
    from forcectl.twin.phantom import temporal_bone_phantom

    a = temporal_bone_phantom(seed=3)
    calls = []
    p1 = runner.derived_data(a, ("k", 1), lambda: calls.append(1) or object())
    p2 = runner.derived_data(a, ("k", 1), lambda: calls.append(1) or object())
    assert p1 is p2 and calls == [1]
    b = a.copy()  # another object with equal content: its own entry
    assert runner.derived_data(b, ("k", 1), object) is not p1
    n = len(runner._DERIVED)
    del b
    gc.collect()
    assert len(runner._DERIVED) == n - 1  # entries go with their anatomy
    # a derived value that refers to its anatomy (a field keeps it) must not keep anatomies forever: bounded
    refs = []
    for _ in range(runner._DERIVED_ANATOMIES + 3):
        c = a.copy()
        runner.derived_data(c, ("holder",), lambda c=c: [c])  # the value holds the anatomy, like a field
        refs.append(weakref.ref(c))
        del c
    gc.collect()
    assert len(runner._DERIVED) <= runner._DERIVED_ANATOMIES
    assert sum(r() is not None for r in refs) <= runner._DERIVED_ANATOMIES  # the oldest were released


def test_runner_kernels_against_numpy():
    from forcectl.admittance import RobotModel
    from forcectl.sim.backends import tip_kinematics, to_base

    model = RobotModel.rems()
    tab, G, row = model.kernel_tables()
    rng = np.random.default_rng(4)
    a = rng.standard_normal(3)
    R_pb = _rotation(a / np.linalg.norm(a), 0.7)
    t_pb = rng.standard_normal(3) * 0.01
    for aligned in (True, False):
        R = np.eye(3) if aligned else R_pb
        p_b, R_b, p_pat, v_pat = np.empty(3), np.empty((3, 3)), np.zeros(3), np.empty(3)
        prev = p_pat.copy()
        for _ in range(5):
            q = model.q_lower + (model.q_upper - model.q_lower) * rng.random(model.nq)
            assert tip_kinematics(q, tab, G, row, R, t_pb, aligned, 1000.0, p_b, R_b, p_pat, v_pat)
            p_ref, R_ref = model.tool_pose(q)
            np.testing.assert_allclose(p_b, p_ref, atol=1e-15)
            np.testing.assert_allclose(R_b, R_ref, atol=1e-15)
            np.testing.assert_allclose(p_pat, R @ p_ref + t_pb, atol=1e-15)
            np.testing.assert_allclose(v_pat, (R @ p_ref + t_pb - prev) * 1000.0, atol=1e-12)
            prev = p_pat.copy()
        f, h = rng.standard_normal(3), rng.standard_normal(6)
        F_T, F_H = np.empty(3), np.empty(6)
        to_base(R.T, aligned, f, h, F_T, F_H)
        np.testing.assert_allclose(F_T, R.T @ f, atol=1e-15)
        np.testing.assert_allclose(F_H, np.r_[R.T @ h[:3], R.T @ h[3:]], atol=1e-15)
    q_bad = np.full(model.nq, np.nan)
    assert not tip_kinematics(q_bad, tab, G, row, R_pb, t_pb, False, 1000.0, p_b, R_b, p_pat, v_pat)


def _rotation(axis, angle):
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


_INTERPRETED = r"""
import json, sys
from forcectl.sim import run_session
r = run_session(None, "novice", True, seed=2, duration=0.1, recording=sys.argv[1], progress=False)
print(json.dumps({"sigma": r.mean_sigma, "removed": r.removed_volume_mm3}))
"""


def test_session_interpreted_equals_compiled(tmp_path):
    """NUMBA_DISABLE_JIT=1 runs every kernel of a session as Python: the same recorded session up to rounding."""
    import json
    import os
    import subprocess
    import sys

    from forcectl.io import read_recording

    out = {}
    for mode in ("0", "1"):
        path = tmp_path / f"s{mode}.mcap"
        env = dict(os.environ, NUMBA_DISABLE_JIT=mode)
        proc = subprocess.run(
            [sys.executable, "-c", _INTERPRETED, str(path)], capture_output=True, text=True, env=env, timeout=900
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[mode] = (json.loads(proc.stdout.strip().splitlines()[-1]), read_recording(path).ticks)
    (a, ta), (b, tb) = out["0"], out["1"]
    assert a["sigma"] == pytest.approx(b["sigma"], abs=1e-12)
    assert a["removed"] == pytest.approx(b["removed"], rel=1e-9, abs=1e-12)
    assert list(ta.columns) == list(tb.columns) and len(ta) == len(tb) == 50
    for c in ta.columns:
        if ta[c].dtype.kind == "f":
            np.testing.assert_allclose(ta[c].to_numpy(), tb[c].to_numpy(), rtol=1e-9, atol=1e-9, err_msg=c)
        else:
            assert ta[c].tolist() == tb[c].tolist(), c


def test_sessions_alternating_between_four_anatomies_keep_their_plans():
    """Each session's anatomy takes two cache entries (itself and its crop): four anatomies in turn rebuild nothing."""
    from forcectl.sim.backends import derived_data
    from forcectl.twin.anatomy import Anatomy
    from forcectl.twin.phantom import temporal_bone_phantom

    base = temporal_bone_phantom()

    def copy():
        return Anatomy(base.labels, base.affine, base.structures, dict(base.label_values), base.convention, "copy")

    pairs = [(copy(), copy()) for _ in range(4)]  # (anatomy, its crop)
    builds = []
    for _ in range(3):
        for i, (anatomy, crop) in enumerate(pairs):
            derived_data(anatomy, "plan", lambda i=i: builds.append(("plan", i)))
            derived_data(crop, "fields", lambda i=i: builds.append(("fields", i)))
    assert sorted(builds) == sorted([("plan", i) for i in range(4)] + [("fields", i) for i in range(4)])


def test_the_recorder_writes_in_the_loop_thread_unless_paced(phantom, plan, tmp_path, monkeypatch):
    """Unpaced, the loop never sleeps: a writer thread would take the GIL mid-tick. Paced, it writes while the loop sleeps."""
    import forcectl.io.recording as recording

    made = []

    class Spy(recording.SessionRecorder):
        def __init__(self, *args, **kwargs):
            made.append(kwargs.get("writer_thread", True))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(recording, "SessionRecorder", Spy)
    unpaced = tmp_path / "unpaced.mcap"
    run_session(phantom, "attending", True, seed=0, duration=0.05, plan=plan, recording=unpaced, progress=False)
    paced = tmp_path / "paced.mcap"
    run_session(
        phantom,
        "attending",
        True,
        seed=0,
        duration=0.05,
        plan=plan,
        recording=paced,
        realtime=True,
        clock=_StepClock(1e-4),
        progress=False,
    )
    assert made == [False, True]
    a, b = read_recording(unpaced), read_recording(paced)
    assert len(a.ticks) == len(b.ticks) == 25 and not a.truncated and not b.truncated
