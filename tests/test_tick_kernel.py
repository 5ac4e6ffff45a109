"""The controller's fused tick (one compiled call, ``forcectl.tick_kernel``) equals the tick stage by stage.

``SituationalAwareController._proceed`` runs stages 2-5 through each concept's Python
method (the path every controller without a twin or with another QP backend takes);
with a twin and the boxqp solver ``step`` runs them in one compiled call and goes on in
Python where the kernel stops. Both must give the same ticks, bit for bit.
"""

from __future__ import annotations

import collections
import copy
import math
import os
import pickle

import numpy as np
import pytest

import forcectl.compiled_tick as compiled_module
import forcectl.tick_result as tick_result_module
from forcectl._jit import KernelEntry
from forcectl.admittance import RobotModel
from forcectl.admittance.fixtures import fixtures_may_apply
from forcectl.classifier import StructureClassifier, classify_distances, threshold_of
from forcectl.config import GainParams, StructureTable
from forcectl.controller import SituationalAwareController
from forcectl.errors import InputError
from forcectl.gains import GainSchedule
from forcectl.sim import DrillingPlan, run_session
from forcectl.tick_kernel import TickStatus
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.twin import DigitalTwin

#: interpreted (NUMBA_DISABLE_JIT=1) every kernel runs as Python: fewer ticks, the same checks
INTERPRETED = os.environ.get("NUMBA_DISABLE_JIT") == "1"
SCALE = 10 if INTERPRETED else 1

_FIELDS = [f for f in tick_result_module.FIELDS if f not in ("timings", "twin", "fault", "solver_error")]


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a is not None and b is not None and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _assert_same_tick(a, b, k: int) -> None:
    for f in _FIELDS:
        assert _same(getattr(a, f), getattr(b, f)), (k, f, getattr(a, f), getattr(b, f))
    assert (a.fault is None) == (b.fault is None), k
    assert (a.twin is None) == (b.twin is None), k
    if a.twin is not None:
        for f in ("distances", "tip_patient", "normal", "closest", "operating", "contacts", "removed_voxels"):
            assert _same(getattr(a.twin, f), getattr(b.twin, f)), (k, f)
        assert a.twin.fields_refreshed == b.twin.fields_refreshed, k


def _controllers(depth: float = 0.2e-3, **kw):
    out = []
    for _ in range(2):
        m = RobotModel.rems()
        q = np.array(m.q_neutral, dtype=np.float64)
        tip, _ = m.tool_pose(q)
        T = np.eye(4)
        T[:3, 3] = np.array([0.0, 0.0, 1e-3 - depth]) - np.asarray(tip)
        twin = DigitalTwin(temporal_bone_phantom(seed=0), registration=T, refresh_rate_hz=100.0)
        ctl = SituationalAwareController(m, twin=twin, **kw)
        ctl.engage(0.0, q)
        out.append((ctl, q))
    _stage_by_stage(out[1][0])
    return out


def _stage_by_stage(ctl) -> None:
    """Make ``ctl`` run the check, then every stage, through the Python methods (no compiled tick)."""
    ctl.compiled = False


@pytest.fixture
def statuses(monkeypatch):
    """Count the statuses the fused kernels return (the whole tick's and the one after a check in Python).

    Counted at the compiled tick's entries (``KernelEntry``), so the ticks run through the
    overloads' entry points as without the count.
    """
    seen: collections.Counter[int] = collections.Counter()

    class CountingEntry(KernelEntry):
        def __call__(self, key, *args):
            res = super().__call__(key, *args)
            seen[int(res[0])] += 1
            return res

    monkeypatch.setattr(compiled_module, "KernelEntry", CountingEntry)
    return seen


def test_drilling_ticks_equal_the_staged_ticks(statuses):
    """Drilling down into the bone (removal, refreshes, contact, decay) and back: every tick identical."""
    (fused, q), (staged, _) = _controllers()
    rng = np.random.default_rng(3)
    t = 0.0
    for k in range(600 // SCALE):
        t += 0.002
        F_H = np.array([0.0, 0.0, -2.0 if k < 400 // SCALE else 1.0, 0.0, 0.0, 0.0]) + rng.normal(size=6) * 0.1
        F_T = np.array([0.0, 0.0, 0.9 if k < 300 // SCALE else 1.6]) + rng.normal(size=3) * 0.05
        drill = k % 50 != 0
        a = fused.step(t, q, F_H, F_T, drill_on=drill)
        b = staged.step(t, q, F_H, F_T, drill_on=drill)
        _assert_same_tick(a, b, k)
        q = q + a.dq * 0.002
    assert statuses[TickStatus.DONE] > 100 // SCALE
    assert statuses[TickStatus.TWIN_REFRESH] > 0  # the twin refreshed its fields from Python
    assert fused.twin is not None and staged.twin is not None
    assert fused.twin.burr.removed_volume_mm3() == staged.twin.burr.removed_volume_mm3()
    assert fused.schedule.state == staged.schedule.state
    assert np.array_equal(fused.safety.latch.ring, staged.safety.latch.ring)


def test_a_schedule_ahead_of_the_tick_latches_the_same_fault(statuses):
    """The gain schedule refusing the tick (its time is ahead) stops the kernel; Python reports it."""
    (fused, q), (staged, _) = _controllers()
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
    for ctl in (fused, staged):
        ctl.step(0.002, q, F_H, F_T)
        ctl.schedule.update(0.5, 0.8, 10.0)  # the schedule is told a later time
    a, b = fused.step(0.004, q, F_H, F_T), staged.step(0.004, q, F_H, F_T)
    _assert_same_tick(a, b, 0)
    assert statuses[TickStatus.GAIN] == 1
    assert a.fault is not None and b.fault is not None and a.fault.signal == b.fault.signal == "t"
    assert a.stopped and a.drill_enabled is False


def test_without_assistance_sigma_is_one_and_the_regime_reported(statuses):
    (fused, q), (staged, _) = _controllers(assist=False)
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.5])  # above cortical bone's 1.3 N
    for k in range(1, 30):
        a, b = fused.step(0.002 * k, q, F_H, F_T), staged.step(0.002 * k, q, F_H, F_T)
        _assert_same_tick(a, b, k)
    assert a.sigma == 1.0 and a.regime == "decay" and statuses[TickStatus.DONE] > 0


@pytest.mark.skipif(INTERPRETED, reason="two interpreted sessions take many minutes; the ticks above run interpreted")
def test_a_session_with_fixtures_equals_the_staged_session(statuses, monkeypatch, tmp_path):
    """A simulated session (the erratic surgeon, the twin's refreshes) gives the same recording, fused or not."""
    from tests.sim.test_sim_pinned import recording_digest

    anatomy = temporal_bone_phantom()
    plan = DrillingPlan.from_anatomy(anatomy)
    kw = {"seed": 5, "duration": 0.6, "plan": plan, "progress": False}
    run_session(anatomy, "erratic", True, recording=tmp_path / "fused.mcap", **kw)
    fused_digest = recording_digest(tmp_path / "fused.mcap")
    counted = dict(statuses)
    monkeypatch.setattr(SituationalAwareController, "compiled", False)
    run_session(anatomy, "erratic", True, recording=tmp_path / "staged.mcap", **kw)
    assert recording_digest(tmp_path / "staged.mcap") == fused_digest
    assert counted.get(TickStatus.DONE, 0) > 0


def test_results_keep_their_values_and_a_copied_controller_ticks_as_the_original(statuses):
    """The results read the compiled tick's output blocks when asked: later ticks and copies change none of them."""
    (ctl, q), (staged, _) = _controllers()
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
    n = 70 // SCALE + 1  # past one chunk of output blocks when compiled
    first = [(ctl.step(0.002 * k, q, F_H, F_T), staged.step(0.002 * k, q, F_H, F_T)) for k in range(1, n)]
    copied = copy.deepcopy(ctl)
    for k in range(n, 2 * n):
        a, b = ctl.step(0.002 * k, q, F_H, F_T), copied.step(0.002 * k, q, F_H, F_T)
        _assert_same_tick(a, b, k)
        _assert_same_tick(a, staged.step(0.002 * k, q, F_H, F_T), k)
        q = q + a.dq * 0.002
    for k, (a, b) in enumerate(first):  # read only now, after the later ticks wrote their own blocks
        _assert_same_tick(a, b, k)
        assert not a.dq.flags.writeable and not a.distances.flags.writeable and not a.twin.normal.flags.writeable
    assert statuses[TickStatus.DONE] > n


def test_fixtures_may_apply_false_proves_no_rows():
    (ctl, q), _ = _controllers(depth=0.2e-3)
    fx, twin = ctl.fixtures, ctl.twin
    assert fx is not None and twin is not None
    m = ctl.model
    p, _R, J = m.tip_and_jacobian(q)
    rng = np.random.default_rng(0)
    lo, hi = twin.anatomy.bounds()
    for _ in range(300 // SCALE):
        x = rng.uniform(lo, hi)
        st = twin.query(x, 0.9)
        rows = fx.rows(st, J, np.array([0.0, 0.0, 0.9]))
        if not fixtures_may_apply(np.array(st.distances), fx.kernel_state):
            assert rows is None
    assert not fixtures_may_apply(np.full(len(twin.names), math.nan), fx.kernel_state)


def test_threshold_of_is_the_classifiers_U():
    table = StructureTable.default()
    cl = StructureClassifier(table)
    rng = np.random.default_rng(1)
    for _ in range(200):
        d = rng.uniform(-1e-3, 3e-3, len(table))
        F = float(rng.uniform(0.0, 2.0))
        op, closest, _ = classify_distances(d, F, *cl.kernel_state)
        assert threshold_of(op, cl.kernel_state.rules) == cl.classify(d, F).U


def test_the_gain_record_copies_pickles_and_takes_new_parameters():
    s = GainSchedule()
    s.update(0.5, 0.8, 0.0)
    s.update(1.0, 0.8, 0.1)
    c, p = copy.deepcopy(s), pickle.loads(pickle.dumps(s))
    assert c.state == s.state == p.state and c.t0 == 0.1
    expected = s.update(1.2, 0.8, 0.2)
    assert c.update(1.2, 0.8, 0.2) == expected and p.update(1.2, 0.8, 0.2) == expected
    c.update(0.0, 0.8, 0.3)  # the copies own their records
    assert s.state.t == 0.2 and s.regime == "decay" and c.regime == "free"
    s.params = GainParams(sigma_high=2.0)
    s.update(0.0, 0.8, 0.3)
    assert s.sigma == 2.0 and s.regime == "free"
    with pytest.raises(InputError, match="backwards"):
        s.update(0.0, 0.8, 0.25)
    assert s.state.t == 0.3  # a refused update changes nothing


def test_approaching_a_fixtured_structure_equals_the_staged_ticks(statuses):
    """Pushing down towards the tegmen plate: the fixtures' rows are built in the compiled tick, the same ticks."""
    from tests.admittance.test_fixtures import DT, placed_twin

    ctls = []
    for _ in range(2):
        m = RobotModel.rems()
        ctl = SituationalAwareController(m, twin=placed_twin(m, 2.5e-3), dt=DT)
        q = np.array(m.q_neutral, dtype=float)
        ctl.engage(0.0, q)
        ctls.append([ctl, q])
    _stage_by_stage(ctls[1][0])
    F_H = np.array([0.0, 0.0, -8.0, 0.0, 0.0, 0.0])
    with_rows = 0
    for k in range(1, 400 // (SCALE // 2 or 1)):
        F_T = np.array([0.0, 0.0, 0.5 if k > 200 // (SCALE // 2 or 1) else 0.0])
        done = statuses[TickStatus.DONE]
        res = [c.step(k * DT, q, F_H, F_T) for c, q in ctls]
        _assert_same_tick(res[0], res[1], k)
        assert ctls[0][0].fixtures.active == ctls[1][0].fixtures.active
        assert ctls[0][0].fixtures.feed == ctls[1][0].fixtures.feed
        with_rows += statuses[TickStatus.DONE] > done and bool(ctls[0][0].fixtures.active or ctls[0][0].fixtures.feed)
        for c, r in zip(ctls, res, strict=True):
            c[1] = c[1] + r.dq * DT
    # the ticks with rows are finished in the kernel (before, they took TickStatus.FIXTURES to Python)
    # interpreted: 80 ticks, the burr comes within the plate's activation distance only on the last few
    assert with_rows > (4 if INTERPRETED else 50) and statuses[TickStatus.FIXTURES] == 0
    assert ctls[0][0].fixtures.active == ("tegmen",)


def test_a_threshold_the_schedule_refuses_latches_the_same_fault(statuses):
    """The twin's table gives U <= the controller's C (tables that differ): the schedule's error, fused or not."""
    import dataclasses

    high = StructureTable(tuple(dataclasses.replace(s, force_threshold=1.5) for s in StructureTable.default()))
    (fused, q), (staged, _) = _controllers(table=high, gains=GainParams(contact_threshold=0.9))
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.1])  # no contact: U = 0.8 N
    # drill off: no bone removed, so no refresh either (its status would come first)
    a, b = fused.step(0.002, q, F_H, F_T, drill_on=False), staged.step(0.002, q, F_H, F_T, drill_on=False)
    _assert_same_tick(a, b, 0)
    assert statuses[TickStatus.GAIN] == 1
    assert a.fault is not None and b.fault is not None and a.fault.signal == b.fault.signal == "U"


def test_ticks_the_check_stops_equal_the_staged_ticks(statuses):
    """The check inside the whole tick's call: a NaN force latches, a reset, 6-vectors, lists, the twin refusing t."""
    (fused, q), (staged, _) = _controllers()
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
    t = 0.0
    for k in range(1, 40):
        t += 0.002
        ft = np.array([np.nan, 0.0, 0.0]) if k == 10 else (np.r_[F_T, 0.0, 0.0, 0.0] if k % 3 == 0 else F_T)
        qk = list(q) if k % 7 == 0 else q  # not an array: the check is its own call
        if k == 20:
            for c in (fused, staged):
                c.reset()
                c.engage(t, q)
        a, b = fused.step(t, qk, F_H, ft), staged.step(t, qk, F_H, ft)
        _assert_same_tick(a, b, k)
        assert (a.fault is not None) == (10 <= k < 20), k
    assert statuses[TickStatus.CHECK] > 0 and statuses[TickStatus.DONE] > 0
    for c in (fused, staged):  # the twin's time ahead of the tick's: the check passes, the twin refuses t
        assert c.twin is not None
        c.twin.update(c.model.tool_pose(q)[0], 0.0, t + 1.0, drill_on=False)
    a, b = fused.step(t + 0.002, q, F_H, F_T), staged.step(t + 0.002, q, F_H, F_T)
    _assert_same_tick(a, b, 40)
    assert a.fault is not None and b.fault is not None and a.fault.signal == b.fault.signal == "t"


def test_an_integer_tick_time_is_the_checked_float_time(statuses):
    """The whole tick takes the time as the check does (a float), for its result and the twin."""
    (fused, q), (staged, _) = _controllers()
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
    a, b = fused.step(1, q, F_H, F_T, drill_on=False), staged.step(1, q, F_H, F_T, drill_on=False)
    _assert_same_tick(a, b, 0)
    assert statuses[TickStatus.DONE] == 1
    assert a.twin is not None and fused.twin is not None
    assert type(a.t) is float and type(a.twin.t) is float and type(fused.twin.t) is float


def test_rows_that_cannot_hold_take_the_solvers_path_with_the_same_rows(statuses):
    """Inside the safety distance with a retreat faster than the joints allow: the compiled solve refuses the
    rows (``SOLVE``), the solver's own path relaxes them, the same ticks and the same fixtures as stage by stage."""
    import dataclasses

    from forcectl.config import StructureTable
    from tests.admittance.test_fixtures import DT, placed_twin

    table = StructureTable(
        tuple(
            dataclasses.replace(s, fixture_gain=5000.0) if s.name == "tegmen" else s for s in StructureTable.default()
        )
    )
    ctls = []
    for _ in range(2):
        m = RobotModel.rems()
        ctl = SituationalAwareController(m, twin=placed_twin(m, 0.05e-3, table), table=table, dt=DT)
        q = np.array(m.q_neutral, dtype=float)
        ctl.engage(0.0, q)
        ctls.append([ctl, q])
    _stage_by_stage(ctls[1][0])
    F_H = np.array([0.0, 0.0, -4.0, 0.0, 0.0, 0.0])
    for k in range(1, 60 // (SCALE // 2 or 1)):
        res = [c.step(k * DT, q, F_H, np.zeros(3)) for c, q in ctls]
        _assert_same_tick(res[0], res[1], k)
        assert ctls[0][0].fixtures.active == ctls[1][0].fixtures.active
        assert ctls[0][0].fixtures.feed == ctls[1][0].fixtures.feed
        for c, r in zip(ctls, res, strict=True):
            c[1] = c[1] + r.dq * DT
    assert statuses[TickStatus.SOLVE] > 0 and ctls[0][0].fixtures.active == ("tegmen",)
