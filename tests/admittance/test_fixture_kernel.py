"""The fixture rows' kernel gives the rows of the NumPy implementation it replaced, bit for bit.

``reference_rows`` is that implementation (the twin's ``surface_normal``, then
``normals @ J[:3]`` and ``(F_T / |F_T|) @ J[:3]`` in NumPy). It is compared
with :meth:`VirtualFixtures.rows` (which runs :func:`fixture_rows_kernel`) and
with :func:`fixtures_tick` (the compiled tick's entry point) as bit patterns,
and with the old code's own outputs recorded from simulated sessions
(``data/fixture_ticks.npz``, written by ``fixture_ticks.py``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from test_fixtures import LABELS, H, placed_twin

from forcectl.admittance import RobotModel
from forcectl.admittance.fixtures import (
    FIXTURE_DTYPE,
    MASK_FIXTURES,
    VirtualFixtures,
    fixtures_may_apply,
    fixtures_tick,
)
from forcectl.config import StructureTable
from forcectl.errors import InputError
from forcectl.twin.anatomy import Anatomy
from forcectl.twin.twin import DigitalTwin

RECORDED = Path(__file__).parent / "data" / "fixture_ticks.npz"


def reference_rows(fx: VirtualFixtures, state, J, F_T=None):
    """The rows as the NumPy implementation computed them: ``(A, b, active, feed)`` (A, b None without rows)."""
    table, twin = fx.twin.table, fx.twin
    limits = table.safety_limits
    d = state.distances.tolist()
    normals, rhs, active = [], [], []
    feed = None
    for name in fx.names:
        i = table.names.index(name)
        s = table[i]
        di = d[i]
        if di < s.fixture_feed_distance and s.fixture_feed_gain > 0.0 and (feed is None or di < feed[0]):
            feed = (di, name, s.fixture_feed_gain, float(limits[i]))
        if not di < s.fixture_activation_distance:
            continue
        sn = twin.surface_normal(i, state.tip_patient)
        if sn is None:
            continue
        normals.append(sn[1])
        rhs.append(-s.fixture_gain * (di - s.fixture_safety_distance))
        active.append(name)
    feed_name = None
    k = len(normals)
    fn = 0.0
    if feed is not None and F_T is not None and state.classification.in_contact:
        fn = math.sqrt(float(F_T @ F_T))
    if fn > 0.0 and feed is not None:
        feed_name = feed[1]
        rhs.append(-feed[2] * max(feed[3] - fn, 0.0))
    if not rhs:
        return None, None, tuple(active), feed_name
    A = np.empty((len(rhs), J.shape[1]))
    if k:
        A[:k] = np.array(normals) @ J[:3]
    if feed_name is not None:
        A[k] = (F_T / fn) @ J[:3]
    return A, np.array(rhs), tuple(active), feed_name


def assert_same_rows(fx: VirtualFixtures, state, J, F_T, what: str) -> int:
    """rows() and fixtures_tick() against the reference; returns the number of rows."""
    A_ref, b_ref, active, feed = reference_rows(fx, state, J, F_T)
    got = fx.rows(state, J, F_T)
    assert (fx.active, fx.feed) == (active, feed), what
    if A_ref is None:
        assert got is None, what
    else:
        assert got is not None, what
        np.testing.assert_array_equal(got[0].view(np.int64), A_ref.view(np.int64), err_msg=what)
        np.testing.assert_array_equal(got[1].view(np.int64), b_ref.view(np.int64), err_msg=what)
    if F_T is None:
        return 0 if A_ref is None else len(b_ref)
    # the compiled tick's entry point: the same rows, and the same fixtures recorded through found()
    C = fx.twin.classifier.contact_threshold
    force = C * 2.0 if state.classification.in_contact else C * 0.5
    fields = tuple(fx.twin.fields.kernel_state)
    if not fixtures_may_apply(state.distances, fx.kernel_state):
        assert A_ref is None, what
        return 0
    m, A, b, mask, feed_k = fixtures_tick(state.distances, state.tip_patient, F_T, force, J, fx.kernel_state, fields)
    fx.found(mask, feed_k)
    assert (fx.active, fx.feed) == (active, feed), what
    assert m == (0 if A_ref is None else len(b_ref)), what
    if m:
        np.testing.assert_array_equal(A[:m].view(np.int64), A_ref.view(np.int64), err_msg=what)
        np.testing.assert_array_equal(b[:m].view(np.int64), b_ref.view(np.int64), err_msg=what)
    return m


def crowded_anatomy() -> Anatomy:
    """A tegmen plate, with the sinus lying on it and the facial nerve crossing both: three fixtures at once."""
    shape = (40, 40, 40)
    idx = np.indices(shape).transpose(1, 2, 3, 0) * H
    x, y, z = idx[..., 0], idx[..., 1], idx[..., 2]
    lab = np.zeros(shape, dtype=np.int16)
    lab[z < 5.1e-3] = LABELS["trabecular_bone"]
    lab[(z < 5.1e-3) & (z > 4.1e-3)] = LABELS["cortical_bone"]
    lab[(z > 1.9e-3) & (z < 2.9e-3)] = LABELS["tegmen"]
    lab[np.hypot(x - 4e-3, z - 3.5e-3) < 0.5e-3] = LABELS["sigmoid_sinus"]
    lab[np.hypot(y - 4.3e-3, z - 3.7e-3) < 0.4e-3] = LABELS["facial_nerve"]
    return Anatomy.from_spacing(lab, (H, H, H), StructureTable.default(), LABELS)


@pytest.fixture(scope="module")
def rems():
    return RobotModel.rems()


def random_states(rng, twin: DigitalTwin, lo, hi, n):
    """Twin states at random tips in the box [lo, hi] [m, patient frame], contact or not, no removal."""
    return [twin.query(rng.uniform(lo, hi), float(rng.choice([0.0, 0.2, 0.6, 1.5]))) for _ in range(n)]


@pytest.mark.parametrize("nv_robot", ["rems", "wide"])
def test_rows_equal_numpy_at_random_tips(rems, nv_robot):
    """Random tips, Jacobians and forces near three crowded fixtures: up to three distance rows and a feed row."""
    rng = np.random.default_rng(11)
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(T[:3, :3]) < 0:
        T[:3, 0] *= -1.0
    twin = DigitalTwin(crowded_anatomy(), registration=T)
    fx = VirtualFixtures(twin.table, twin)
    nv = 5 if nv_robot == "rems" else 7
    seen = set()
    states = random_states(rng, twin, np.array([1e-3, 1e-3, 2.6e-3]), np.array([7e-3, 7e-3, 7.5e-3]), 400)
    for k, state in enumerate(states):
        J = rems.jacobian(np.array(rems.q_neutral)) if nv == 5 and k % 2 else rng.normal(size=(6, nv))
        F_T = rng.normal(size=3) * 10.0 ** rng.uniform(-2, 1)
        m = assert_same_rows(fx, state, J, F_T, f"tick {k}")
        seen.add((len(fx.active), fx.feed is not None))
        assert_same_rows(fx, state, J, None, f"tick {k} without F_T")
        assert m <= 4
    assert {(2, False), (3, False), (1, True), (0, True)} <= seen  # the shapes NumPy sums differently


def test_rows_equal_numpy_near_the_plate(rems):
    """The plate twin of the fixture tests: the REMS at random joints near the neutral configuration."""
    rng = np.random.default_rng(5)
    twin = placed_twin(rems, 1.0e-3)
    fx = VirtualFixtures(twin.table, twin)
    q0 = np.array(rems.q_neutral)
    counted = 0
    for k in range(200):
        q = q0 + rng.normal(size=q0.size) * np.array([1e-3, 1e-3, 1e-3, 0.02, 0.02])
        p, _, J = rems.tip_and_jacobian(q)
        state = twin.update(p, float(rng.choice([0.0, 0.9])), k * 0.002, drill_on=False)
        counted += assert_same_rows(fx, state, J, rng.normal(size=3), f"tick {k}") > 0
    assert counted > 50


@pytest.mark.parametrize("anatomy", ["phantom", "drawn1"])
def test_rows_equal_the_recorded_ones(anatomy):
    """Ticks of two simulated sessions (a feed row, a distance row, both, none): the old code's recorded rows."""
    data = np.load(RECORDED)
    if anatomy == "phantom":
        from forcectl.twin.phantom import temporal_bone_phantom

        anat = temporal_bone_phantom()
    else:
        from forcectl.twin.family import drawn_anatomy

        anat = drawn_anatomy(1)
    from forcectl.sim import DrillingPlan
    from forcectl.sim.runner import session_anatomy

    anat = session_anatomy(anat, DrillingPlan.from_anatomy(anat))  # the sessions' crop of the anatomy
    twin = DigitalTwin(
        anat, registration=data[f"{anatomy}-registration"], burr_radius=float(data[f"{anatomy}-burr_radius"])
    )
    fx = VirtualFixtures(twin.table, twin)
    state0 = twin.query(data[f"{anatomy}-tip"][0])
    rows = data[f"{anatomy}-rows"]
    assert set(rows.tolist()) == {0, 1, 2}
    for k in range(rows.size):
        cls = state0.classification._replace(in_contact=bool(data[f"{anatomy}-contact"][k]))
        state = dataclasses.replace(
            state0, tip_patient=data[f"{anatomy}-tip"][k], distances=data[f"{anatomy}-distances"][k], classification=cls
        )
        J, F_T = data[f"{anatomy}-J"][k], data[f"{anatomy}-F_T"][k]
        got = fx.rows(state, J, F_T)
        active = tuple(n for i, n in enumerate(fx.names) if int(data[f"{anatomy}-active"][k]) >> i & 1)
        feed = int(data[f"{anatomy}-feed"][k])
        assert (fx.active, fx.feed) == (active, None if feed < 0 else fx.names[feed]), k
        m = int(rows[k])
        if m == 0:
            assert got is None, k
            continue
        assert got is not None
        np.testing.assert_array_equal(got[0].view(np.int64), data[f"{anatomy}-A"][k, :m].view(np.int64), err_msg=str(k))
        np.testing.assert_array_equal(got[1].view(np.int64), data[f"{anatomy}-b"][k, :m].view(np.int64), err_msg=str(k))
        assert_same_rows(fx, state, J, F_T, f"recorded tick {k}")


def test_rows_refuse_malformed_inputs(rems):
    twin = placed_twin(rems, 1.0e-3)
    fx = VirtualFixtures(twin.table, twin)
    p, _, J = rems.tip_and_jacobian(np.array(rems.q_neutral))
    state = twin.update(p, 0.0, 0.0, drill_on=False)
    with pytest.raises(InputError, match="signal J"):
        fx.rows(state, J[:3])
    with pytest.raises(InputError, match="signal J"):
        fx.rows(state, "J")
    with pytest.raises(InputError, match="signal F_T"):
        fx.rows(state, J, np.zeros(6))
    with pytest.raises(InputError, match="signal state"):
        fx.rows(dataclasses.replace(state, tip_patient=np.array([np.nan, 0.0, 0.0])), J)
    assert fx.rows(state, J.tolist()) is not None  # numbers that are not an array are fine


def test_more_fixtures_than_the_mask_go_to_python():
    """fixtures_tick computes nothing with more fixtures than it can report in its mask (the tick's Python rows do)."""
    n = MASK_FIXTURES + 1
    recs = np.zeros(n, dtype=FIXTURE_DTYPE)
    recs["index"] = np.arange(n)
    recs["activation"] = 1.0
    raw = recs.view(np.uint8)
    d = np.zeros(n)
    fields = (np.zeros(0, np.float32), np.zeros(0, np.uint8), np.zeros((3, 4)))
    assert fixtures_may_apply(d, raw)
    m, A, b, mask, feed = fixtures_tick(d, np.zeros(3), np.ones(3), 1.0, np.zeros((6, 5)), raw, fields)
    assert (m, mask, feed) == (-1, 0, -1) and A.shape == (n + 1, 5) and b.shape == (n + 1,)


def test_a_table_without_fixtures_gives_no_rows(rems):
    table = StructureTable(tuple(dataclasses.replace(s, fixture=False) for s in StructureTable.default()))
    twin = placed_twin(rems, 0.5e-3, table)
    fx = VirtualFixtures(table, twin)
    p, _, J = rems.tip_and_jacobian(np.array(rems.q_neutral))
    state = twin.update(p, 0.9, 0.0, drill_on=False)
    assert fx.names == () and fx.rows(state, J, np.ones(3)) is None and (fx.active, fx.feed) == ((), None)
    assert not fixtures_may_apply(state.distances, fx.kernel_state)
    fields = tuple(twin.fields.kernel_state)
    assert fixtures_tick(state.distances, state.tip_patient, np.ones(3), 0.9, J, fx.kernel_state, fields)[0] == 0
