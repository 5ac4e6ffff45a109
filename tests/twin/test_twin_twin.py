"""DigitalTwin: burr-surface distances, operating structure, registration, drilling, refresh schedule."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.config import Structure, StructureTable
from forcectl.errors import ConfigError, InputError
from forcectl.twin.anatomy import Anatomy
from forcectl.twin.twin import DigitalTwin, TwinState

H = 0.2e-3  # voxel size [m]
NAMES = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")
LABELS = {name: i + 1 for i, name in enumerate(NAMES)}
TOP = 8e-3  # z of the bone top surface [m]
NERVE = (6e-3, TOP - 3e-3, 0.6e-3)  # nerve rod along y: x, z of its axis, radius [m]


def block_anatomy(exposed_nerve: bool = False) -> Anatomy:
    shape = (60, 60, 60)
    idx = np.indices(shape).transpose(1, 2, 3, 0) * H
    x, y, z = idx[..., 0], idx[..., 1], idx[..., 2]
    lab = np.zeros(shape, dtype=np.int16)
    top = TOP - 0.5 * H  # voxel centres at z <= TOP - H are bone: the surface lies half-way, at TOP - H/2
    lab[(z <= top) & (x > 1e-3) & (y > 1e-3)] = LABELS["trabecular_bone"]
    lab[(z <= top) & (z > top - 1.5e-3) & (x > 1e-3) & (y > 1e-3)] = LABELS["cortical_bone"]
    nerve_z = TOP + 0.2e-3 if exposed_nerve else NERVE[1]  # exposed: lying on top of the bone
    lab[(np.hypot(x - NERVE[0], z - nerve_z) < NERVE[2]) & (y > 1e-3)] = LABELS["facial_nerve"]
    lab[(z < top - 5e-3) & (z > top - 6e-3) & (x > 8e-3) & (y > 1e-3)] = LABELS["tegmen"]
    lab[(np.hypot(y - 4e-3, z - (top - 4.5e-3)) < 1e-3) & (x > 1e-3) & (x < 5e-3)] = LABELS["sigmoid_sinus"]
    return Anatomy.from_spacing(lab, (H, H, H), StructureTable.default(), LABELS)


@pytest.fixture(scope="module")
def anatomy() -> Anatomy:
    return block_anatomy()


def rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_distances_are_from_the_burr_surface(anatomy):
    twin = DigitalTwin(anatomy, burr_radius=0.5e-3, drilling=False)
    p = np.array([6e-3, 6e-3, TOP + 0.6e-3])
    state = twin.query(p)
    centre = twin.fields.distances(p)
    np.testing.assert_allclose(state.distances, centre - 0.5e-3)
    # the bone surface lies at TOP - H/2: the burr surface is 0.6 mm + H/2 - 0.5 mm above it (inside the
    # bone field's own band, gamma + r + 0.5 mm = 1.0 mm from the surface)
    assert twin.fields.bands[3] == pytest.approx(1.0e-3)
    assert state.distance("cortical_bone") == pytest.approx(0.6e-3 + 0.5 * H - 0.5e-3, abs=0.5 * H)
    assert state.closest == "cortical_bone"
    assert not state.in_contact and state.contacts == ()
    np.testing.assert_allclose(state.normal, [0.0, 0.0, 1.0], atol=1e-6)
    # touching: the burr centre one radius above the surface gives about 0
    touch = twin.query([6e-3, 6e-3, TOP - 0.5 * H + 0.5e-3])
    assert touch.distance("cortical_bone") == pytest.approx(0.0, abs=0.5 * H)


def test_operating_structure_with_force_above_and_below_C(anatomy):
    twin = DigitalTwin(anatomy, drilling=False)
    # burr centre above the nerve, inside the bone: surface distance to the nerve below 1.5 mm
    p = np.array([NERVE[0], 6e-3, NERVE[1] + NERVE[2] + 1e-3 + 1.0e-3])
    below = twin.query(p, force_norm=0.2)
    above = twin.query(p, force_norm=0.5)
    assert below.operating is None and not below.classification.in_contact
    assert above.classification.in_contact
    # inside the cortical/trabecular bone, bone is the closest (negative distance), but the nerve is
    # within its 1.5 mm margin: under the default "critical_first" rule the nerve operates
    assert above.closest in ("cortical_bone", "trabecular_bone")
    assert 0 < above.distance("facial_nerve") < 1.5e-3
    assert above.operating == "facial_nerve" and above.classification.U == pytest.approx(0.8)
    # the literal "closest" rule lets the bone operate
    literal = DigitalTwin(anatomy, drilling=False, classifier_rule="closest").query(p, force_norm=0.5)
    assert literal.operating == literal.closest and literal.classification.U == pytest.approx(1.3)


def test_operating_nerve_when_closest():
    # an exposed nerve on the bone: the burr 0.5 mm above it has the nerve as its operating structure
    an = block_anatomy(exposed_nerve=True)
    twin = DigitalTwin(an, burr_radius=0.5e-3)
    p = [NERVE[0], 6e-3, TOP + 0.2e-3 + NERVE[2] + 0.5e-3 + 0.5e-3]
    state = twin.query(p, force_norm=0.5)
    assert state.closest == "facial_nerve"
    # the voxelised nerve top lies half a voxel above its top voxel centre in this column
    column = an.labels[round(p[0] / H), round(p[1] / H), :] == LABELS["facial_nerve"]
    top = np.flatnonzero(column).max() * H + 0.5 * H
    assert state.distance("facial_nerve") == pytest.approx(p[2] - top - 0.5e-3, abs=1e-5)
    assert state.operating == "facial_nerve" and state.classification.U == pytest.approx(0.8)
    assert twin.query(p, force_norm=0.1).operating is None
    # 2 mm above the nerve it is outside its 1.5 mm margin: no operating structure (fallback)
    far = twin.query([NERVE[0], 6e-3, TOP + 0.2e-3 + NERVE[2] + 0.5e-3 + 2e-3], force_norm=0.5)
    assert far.closest == "facial_nerve" and far.operating is None and far.classification.fallback


def test_registration_transform_applied(anatomy):
    R = rotation([0.3, -0.5, 1.0], 0.7)
    t = np.array([0.05, -0.02, 0.1])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    twin = DigitalTwin(anatomy, registration=T, drilling=False)
    ident = DigitalTwin(anatomy, drilling=False)
    rng = np.random.default_rng(3)
    for k, p_patient in enumerate(rng.uniform([1e-3, 1e-3, 2e-3], [11e-3, 11e-3, 10e-3], size=(20, 3))):
        p_base = R.T @ (p_patient - t)
        s = twin.update(p_base, 0.4, 0.001 * k, drill_on=False)
        np.testing.assert_allclose(s.tip_patient, p_patient, atol=1e-12)
        np.testing.assert_allclose(s.distances, ident.query(p_patient, 0.4).distances, atol=1e-12)
    np.testing.assert_allclose(twin.base_to_patient([0.0, 0.0, 0.0]), t)
    assert not twin.registration.flags.writeable


def test_drilling_through_update_removes_bone_and_contact_is_exact(anatomy):
    twin = DigitalTwin(anatomy, refresh_rate_hz=50.0)
    above = twin.update([6e-3, 6e-3, TOP + 2e-3], 0.0, 0.0)
    assert not above.in_contact and above.removed_volume_mm3["cortical_bone"] == 0.0
    s = twin.update([6e-3, 6e-3, TOP + 0.2e-3], 1.0, 0.001)  # the burr dips 0.9 mm into the bone
    assert s.in_contact and s.contacts == ("cortical_bone",)
    assert s.removed_voxels > 0
    assert s.removed_volume_mm3["cortical_bone"] == pytest.approx(s.removed_voxels * (H * 1e3) ** 3)
    assert s.distance("cortical_bone") <= 0.0
    # no drilling while the drill is off: probing the same spot again changes nothing
    off = twin.update([6e-3, 6e-3, TOP + 0.1e-3], 1.0, 0.002, drill_on=False)
    assert off.removed_voxels == 0
    assert off.removed_volume_mm3 == s.removed_volume_mm3
    with pytest.raises(TypeError):
        s.removed_volume_mm3["cortical_bone"] = 0.0  # type: ignore[index]
    with pytest.raises(ValueError):
        s.distances[0] = 1.0


def test_refresh_is_scheduled_by_t(anatomy):
    twin = DigitalTwin(anatomy, refresh_rate_hz=50.0)
    x, y = 6e-3, 6e-3
    first = twin.update([x, y, TOP + 0.3e-3], 1.0, 0.0)
    assert first.removed_voxels > 0 and first.fields_refreshed  # first removal: refreshed at once
    refreshed = []
    for k in range(1, 25):
        s = twin.update([x + 0.05e-3 * k, y, TOP + 0.3e-3], 1.0, 0.002 * k)
        refreshed.append(s.fields_refreshed)
    # at 500 Hz updates and 50 Hz refresh, at most one refresh per 10 ticks
    ticks = [k + 1 for k, r in enumerate(refreshed) if r]
    assert ticks and all(b - a >= 10 for a, b in zip(ticks, ticks[1:], strict=False))
    assert all(t % 10 == 0 for t in ticks)


def test_query_has_no_side_effects(anatomy):
    twin = DigitalTwin(anatomy)
    p = [6e-3, 6e-3, TOP + 0.2e-3]
    q = twin.query(p, 1.0)
    assert q.in_contact and q.removed_voxels == 0 and np.isnan(q.t)
    assert not twin.burr.removed_mask.any()
    again = twin.query(p, 1.0)
    np.testing.assert_array_equal(q.distances, again.distances)


def test_injury_reported_per_critical_structure(anatomy):
    twin = DigitalTwin(anatomy)
    x, y = NERVE[0], 6e-3
    for k, z in enumerate(np.linspace(TOP + 0.5e-3, NERVE[1] + NERVE[2] + 0.6e-3, 40)):
        s = twin.update([x, y, z], 1.0, 0.002 * k)
    assert set(s.injury_voxels) == {"facial_nerve", "tegmen", "sigmoid_sinus"}
    assert s.injury_voxels["facial_nerve"] > 0 and s.total_injury_voxels == s.injury_voxels["facial_nerve"]
    assert "facial_nerve" in s.contacts and s.distance("facial_nerve") <= 0.0


def test_state_is_frozen_and_names_resolve(anatomy):
    twin = DigitalTwin(anatomy, drilling=False)
    s = twin.query([6e-3, 6e-3, TOP + 3e-3])
    assert isinstance(s, TwinState)
    with pytest.raises(AttributeError):
        s.closest = "x"  # type: ignore[misc]
    assert s.names == NAMES
    with pytest.raises(ConfigError):
        s.distance("no_such_structure")


def test_custom_table_and_bad_input(anatomy):
    table = StructureTable.default().with_thresholds({"facial_nerve": 0.6})
    twin = DigitalTwin(anatomy, table=table, drilling=False)
    assert twin.classifier.table is table
    wrong = StructureTable((Structure("nerve", "critical", 1e-3, 0.8),))
    with pytest.raises(ConfigError, match="table"):
        DigitalTwin(anatomy, table=wrong)
    bad = np.eye(4)
    bad[0, 0] = -1.0  # a reflection is not a rigid registration
    with pytest.raises(ConfigError, match="registration"):
        DigitalTwin(anatomy, registration=bad)
    with pytest.raises(ConfigError, match="refresh_rate_hz"):
        DigitalTwin(anatomy, refresh_rate_hz=0.0)
    with pytest.raises(InputError, match="tip_position_base"):
        twin.update([0.0, np.nan, 0.0], 0.0, 0.0)
    with pytest.raises(InputError, match="force_norm"):
        twin.update([0.0, 0.0, 0.0], -1.0, 0.0)
    twin.update([0.0, 0.0, 0.0], 0.0, 1.0)
    with pytest.raises(InputError, match="t"):
        twin.update([0.0, 0.0, 0.0], 0.0, 0.5)


def test_contact_is_exact_including_the_skipped_footprint(anatomy):
    """in_contact equals the brute-force footprint test everywhere, with fresh and with stale bone fields."""
    twin = DigitalTwin(anatomy, refresh_rate_hz=1e-3)  # refresh at the first removal only, then stale
    lo = np.array([10, 20, 25])  # voxel box holding every sampled point + the burr radius
    hi = np.array([52, 42, 60])
    sl = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    X = anatomy.voxel_to_world(np.indices(tuple(hi - lo)).reshape(3, -1).T + lo)
    labelled = anatomy.labels[sl].reshape(-1) > 0
    r = twin.burr_radius
    rng = np.random.default_rng(11)

    def brute(p):
        present = labelled & ~twin.burr.removed_mask[sl].reshape(-1)
        return bool(np.any(present & (np.sum((X - p) ** 2, axis=1) <= r * r)))

    for k in range(3):  # carve a few holes, the fields go stale after the first refresh
        twin.update([4e-3 + 1.5e-3 * k, 6e-3, TOP - 0.2e-3], 1.0, 0.001 * k)
    assert twin.burr.dirty
    P = np.column_stack(
        [rng.uniform(3e-3, 9e-3, 300), rng.uniform(5e-3, 7e-3, 300), rng.uniform(TOP - 1.5e-3, TOP + 2.5e-3, 300)]
    )
    assert np.all(anatomy.world_to_voxel(P) - r / H >= lo) and np.all(anatomy.world_to_voxel(P) + r / H < hi - 1)
    hits = 0
    for p in P:
        contact = twin.query(p, 0.5).in_contact
        assert contact == brute(p)
        hits += contact
    assert 30 < hits < 270  # both outcomes are exercised


def test_far_away_tip_reports_the_band(anatomy):
    twin = DigitalTwin(anatomy)
    s = twin.update([1.0, -2.0, 3.0], 0.5, 0.0)  # metres away from the volume
    np.testing.assert_allclose(s.distances, twin.fields.band - twin.burr_radius)
    assert not s.in_contact and s.operating is None and s.classification.fallback
    np.testing.assert_array_equal(s.normal, np.zeros(3))


def test_deepcopy_gives_an_independent_twin_and_states_pickle(anatomy):
    import copy
    import pickle

    twin = DigitalTwin(anatomy)
    twin.update([6e-3, 6e-3, TOP + 2e-3], 0.0, 0.0)
    clone = copy.deepcopy(twin, memo={id(anatomy): anatomy})  # share the (immutable) anatomy
    s = twin.update([6e-3, 6e-3, TOP + 0.2e-3], 1.0, 0.001)  # drills the original only
    assert s.removed_voxels > 0
    assert not clone.burr.removed_mask.any()
    q = clone.query([6e-3, 6e-3, TOP + 0.2e-3], 1.0)
    assert q.in_contact and q.removed_volume_mm3["cortical_bone"] == 0.0
    np.testing.assert_allclose(clone.fields.field(3), DigitalTwin(anatomy).fields.field(3))
    back = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(back.distances, s.distances)
    assert back.removed_volume_mm3 == s.removed_volume_mm3 and back.injury_voxels == s.injury_voxels
    with pytest.raises(TypeError):
        back.injury_voxels["tegmen"] = 1  # type: ignore[index]
