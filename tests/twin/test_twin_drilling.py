"""Burr drilling: removal only of bone, unique injury counting, removed volume, dirty refresh."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.errors import InputError
from forcectl.twin.anatomy import Anatomy
from forcectl.twin.drilling import BurrDrilling
from forcectl.twin.sdf import SignedDistanceField

H = 0.2e-3  # voxel size [m]
NAMES = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")
LABELS = {name: i + 1 for i, name in enumerate(NAMES)}


def block_anatomy(shape=(60, 60, 50), spacing=(H, H, H)) -> Anatomy:
    """Bone block (cortical top layer over trabecular) with a nerve rod, a tegmen plate, a sinus tube."""
    idx = np.indices(shape).transpose(1, 2, 3, 0) * np.asarray(spacing)
    x, y, z = idx[..., 0], idx[..., 1], idx[..., 2]
    lab = np.zeros(shape, dtype=np.int16)
    top = (shape[2] - 10) * spacing[2]
    lab[(z <= top) & (x > 1e-3) & (y > 1e-3)] = LABELS["trabecular_bone"]
    lab[(z <= top) & (z > top - 1.5e-3) & (x > 1e-3) & (y > 1e-3)] = LABELS["cortical_bone"]
    lab[(np.hypot(x - 6e-3, z - (top - 3e-3)) < 0.6e-3) & (y > 1e-3)] = LABELS["facial_nerve"]
    lab[(z < top - 5e-3) & (z > top - 6e-3) & (x > 8e-3) & (y > 1e-3)] = LABELS["tegmen"]
    lab[(np.hypot(y - 4e-3, z - (top - 4.5e-3)) < 1e-3) & (x > 1e-3) & (x < 5e-3)] = LABELS["sigmoid_sinus"]
    return Anatomy.from_spacing(lab, spacing, StructureTable.default(), LABELS)


@pytest.fixture(scope="module")
def anatomy() -> Anatomy:
    return block_anatomy()


def fresh(anatomy):
    sdf = SignedDistanceField.build(anatomy)
    return sdf, BurrDrilling(anatomy, sdf, burr_radius=1e-3)


def footprint_reference(anatomy, c, r):
    """Brute force: voxel centres within r of c."""
    X = anatomy.voxel_to_world(np.indices(anatomy.shape).reshape(3, -1).T)
    return np.linalg.norm(X - c, axis=1) <= r


def test_footprint_matches_brute_force_and_removes_only_bone(anatomy):
    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    c = np.array([6.03e-3, 6.11e-3, top - 2.2e-3])  # the burr reaches into the nerve rod below
    inside = footprint_reference(anatomy, c, 1e-3).reshape(anatomy.shape)
    labels = anatomy.labels
    res = drill.drill(c)
    bone = np.isin(labels, [LABELS["cortical_bone"], LABELS["trabecular_bone"]])
    nerve = labels == LABELS["facial_nerve"]
    np.testing.assert_array_equal(drill.removed_mask, inside & bone)
    np.testing.assert_array_equal(drill.injured_mask, inside & nerve)
    assert res.removed_voxels == int((inside & bone).sum()) > 0
    assert res.new_injury_voxels == int((inside & nerve).sum()) > 0
    present = sorted({NAMES.index(n) for n in NAMES if (inside & (labels == LABELS[n])).any()})
    assert list(res.structures) == present
    # critical voxels are never removed: the nerve occupancy is unchanged
    np.testing.assert_array_equal(drill.occupancy("facial_nerve"), nerve)
    np.testing.assert_array_equal(drill.occupancy("trabecular_bone"), (labels == LABELS["trabecular_bone"]) & ~inside)


def test_injury_counts_unique_voxels_and_removed_volume(anatomy):
    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    c = np.array([6.0e-3, 6.0e-3, top - 2.4e-3])
    first = drill.drill(c)
    again = drill.drill(c)  # the same footprint: no new injury, nothing left to remove
    assert again.new_injury_voxels == 0 and again.removed_voxels == 0
    assert again.in_contact and NAMES.index("facial_nerve") in again.structures
    injury = drill.injury_voxels()
    assert injury["facial_nerve"] == first.new_injury_voxels
    assert set(injury) == {"facial_nerve", "tegmen", "sigmoid_sinus"}
    vol = drill.removed_volume_mm3()
    assert vol["facial_nerve"] == 0.0
    total_mm3 = drill.removed_mask.sum() * (H * 1e3) ** 3
    assert vol["cortical_bone"] + vol["trabecular_bone"] == pytest.approx(total_mm3)
    # a sphere of 1 mm radius holds about 4.19 mm^3; part of it is nerve here
    assert 0 < total_mm3 + injury["facial_nerve"] * (H * 1e3) ** 3 == pytest.approx(4 / 3 * np.pi, rel=0.05)
    # shifting the burr counts only the newly covered nerve voxels
    moved = drill.drill(c + np.array([0.0, 0.4e-3, 0.0]))
    assert drill.injury_voxels()["facial_nerve"] == first.new_injury_voxels + moved.new_injury_voxels
    assert drill.injury_voxels()["facial_nerve"] == int(drill.injured_mask.sum())


def test_count_snapshots_keep_the_counts_of_their_step(anatomy):
    """removed_volume_mm3 / injury_voxels are snapshots: read after more drilling, they still give their step's counts."""
    import pickle

    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    c = np.array([6.0e-3, 6.0e-3, top - 2.4e-3])
    drill.drill(c)
    vol, inj = drill.removed_volume_mm3(), drill.injury_voxels()  # not read yet
    removed, injured = drill.removed_voxels, drill.injury_counts
    moved = drill.drill(c + np.array([0.0, 0.4e-3, 0.0]))
    assert moved.removed_voxels > 0 and moved.new_injury_voxels > 0
    v = drill.voxel_volume_mm3
    assert dict(vol) == {n: float(removed[i]) * v for i, n in enumerate(NAMES)}
    assert dict(inj) == {n: int(injured[i]) for i, n in enumerate(NAMES) if n in inj}
    assert set(inj) == {"facial_nerve", "tegmen", "sigmoid_sinus"} and len(vol) == len(NAMES)
    later = drill.injury_voxels()
    assert later["facial_nerve"] == inj["facial_nerve"] + moved.new_injury_voxels
    assert later != inj and drill.removed_volume_mm3() != vol
    assert pickle.loads(pickle.dumps(vol)) == vol and pickle.loads(pickle.dumps(later)) == later
    with pytest.raises(TypeError):
        vol["cortical_bone"] = 0.0  # type: ignore[index]


def test_contact_has_no_side_effects_and_reports_structures(anatomy):
    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    before = sdf.field(3).copy()
    res = drill.contact([6e-3, 6e-3, top + 0.5e-3])
    assert res.structures == (NAMES.index("cortical_bone"),) and res.removed_voxels == 0
    assert not drill.removed_mask.any() and not drill.dirty
    np.testing.assert_array_equal(sdf.field(3), before)
    assert not drill.contact([6e-3, 6e-3, top + 1.5e-3]).in_contact  # 1.5 mm above the bone
    assert drill.drill([-1.0, 0.0, 0.0]).structures == ()  # far outside the volume


def test_burr_at_volume_edge_clips_without_error(anatomy):
    sdf, drill = fresh(anatomy)
    hi = (np.array(anatomy.shape) - 1) * H
    res = drill.drill([hi[0], hi[1], 0.1e-3])  # corner of the volume, inside trabecular bone
    inside = footprint_reference(anatomy, np.array([hi[0], hi[1], 0.1e-3]), 1e-3)
    assert res.removed_voxels == int(inside.sum()) > 0


def stroke(drill, start, end, n=11):
    for s in np.linspace(0.0, 1.0, n):
        drill.drill(start + s * (end - start))


def rebuilt(anatomy, drill):
    occ = [drill.occupancy(name) for name in NAMES]
    return SignedDistanceField.build(anatomy, occupancies=occ)


def test_dirty_refresh_matches_full_rebuild_within_one_voxel(anatomy):
    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    start = np.array([4.0e-3, 7.0e-3, top - 0.6e-3])
    stroke(drill, start, start + np.array([1e-3, 0.0, -0.3e-3]))
    assert drill.dirty
    stale = sdf.distances_batch(anatomy.voxel_to_world(np.argwhere(drill.removed_mask)))
    assert np.all(stale[:, 3:].min(axis=1) < 0)  # stale bone fields still see the removed bone
    box_lo, box_hi = drill.dirty_box(3)
    assert drill.refresh() == 2 and not drill.dirty
    ref = rebuilt(anatomy, drill)
    # compare on every voxel centre within the dirty box grown by two bands
    pad = int(np.ceil(sdf.band / H)) * 2
    lo = np.maximum(np.array(box_lo) - pad, 0)
    hi = np.minimum(np.array(box_hi) + pad, anatomy.shape)
    ijk = np.indices(tuple(hi - lo)).reshape(3, -1).T + lo
    P = anatomy.voxel_to_world(ijk)
    a = sdf.distances_batch(P)
    b = ref.distances_batch(P)
    in_band = np.abs(b) < sdf.band
    assert np.abs(a - b)[in_band].max() <= H
    # in fact the refresh is exact here (same edt on the same occupancy)
    assert np.abs(a - b)[in_band].max() < 1e-6
    # critical fields never change
    np.testing.assert_array_equal(sdf.field(0), ref.field(0))
    # the removed voxels are now outside the bone fields
    fresh_d = sdf.distances_batch(anatomy.voxel_to_world(np.argwhere(drill.removed_mask)))
    assert np.all(fresh_d[:, 3] > 0) and np.all(fresh_d[:, 4] > 0)


def test_refresh_only_touches_the_dirty_region(anatomy):
    sdf, drill = fresh(anatomy)
    top = (anatomy.shape[2] - 10) * H
    before = sdf.field(3).copy()
    drill.drill([4.0e-3, 7.0e-3, top - 0.5e-3])
    (dlo, dhi) = drill.dirty_box(3)
    drill.refresh()
    changed = np.argwhere(sdf.field(3) != before) + np.array(sdf.box(3)[0])
    pad = np.ceil(sdf.band / H) + 1
    assert changed.size > 0
    assert np.all(changed.min(axis=0) >= np.array(dlo) - pad)
    assert np.all(changed.max(axis=0) < np.array(dhi) + pad)


def test_anisotropic_drilling_footprint():
    sp = (0.15e-3, 0.2e-3, 0.3e-3)
    an = block_anatomy(shape=(70, 50, 40), spacing=sp)
    sdf = SignedDistanceField.build(an)
    drill = BurrDrilling(an, sdf, burr_radius=0.8e-3)
    c = np.array([5.0e-3, 5.0e-3, 4.0e-3])
    drill.drill(c)
    inside = footprint_reference(an, c, 0.8e-3).reshape(an.shape)
    bone = np.isin(an.labels, [LABELS["cortical_bone"], LABELS["trabecular_bone"]])
    np.testing.assert_array_equal(drill.removed_mask, inside & bone)
    drill.refresh()
    ref = rebuilt(an, drill)
    P = an.voxel_to_world(np.argwhere(inside))
    np.testing.assert_allclose(sdf.distances_batch(P), ref.distances_batch(P), atol=max(sp))


def test_bad_burr_centre_raises(anatomy):
    sdf, drill = fresh(anatomy)
    with pytest.raises(InputError, match="burr_centre"):
        drill.drill([0.0, np.inf, 0.0])
    with pytest.raises(InputError, match="burr_centre"):
        drill.contact([0.0, 0.0])


def test_rotated_affine_footprint_matches_brute_force(anatomy):
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    affine = np.eye(4)
    affine[:3, :3] = R * H
    affine[:3, 3] = [0.02, 0.01, -0.03]
    rot = Anatomy(anatomy.labels, affine, anatomy.structures, anatomy.label_values)
    sdf = SignedDistanceField.build(rot)
    drill = BurrDrilling(rot, sdf, burr_radius=0.9e-3)
    centre = rot.voxel_to_world([30.3, 29.6, 30.2])
    res = drill.drill(centre)
    inside = footprint_reference(rot, centre, 0.9e-3).reshape(rot.shape)
    bone = np.isin(rot.labels, [LABELS["cortical_bone"], LABELS["trabecular_bone"]])
    np.testing.assert_array_equal(drill.removed_mask, inside & bone)
    assert res.removed_voxels == int((inside & bone).sum()) > 0


def test_refresh_exact_when_a_protrusion_is_drilled_off():
    """Removing a thin bone pillar changes outside distances up to a band away: still exact."""
    shape = (50, 50, 50)
    idx = np.indices(shape).transpose(1, 2, 3, 0) * H
    x, y, z = idx[..., 0], idx[..., 1], idx[..., 2]
    lab = np.zeros(shape, dtype=np.int16)
    lab[z <= 3e-3] = LABELS["trabecular_bone"]
    lab[(z > 3e-3) & (z <= 6e-3) & (np.hypot(x - 5e-3, y - 5e-3) <= 0.4e-3)] = LABELS["cortical_bone"]  # the pillar
    lab[(z <= 3e-3) & (z > 2.4e-3) & (x < 1e-3)] = LABELS["cortical_bone"]
    lab[(z < 1e-3) & (x > 8e-3)] = LABELS["facial_nerve"]
    lab[(z < 1e-3) & (x < 1e-3)] = LABELS["tegmen"]
    lab[(z < 1e-3) & (y > 8e-3)] = LABELS["sigmoid_sinus"]
    an = Anatomy.from_spacing(lab, (H, H, H), StructureTable.default(), LABELS)
    sdf = SignedDistanceField.build(an)
    drill = BurrDrilling(an, sdf, burr_radius=0.8e-3)
    for zc in np.linspace(6.5e-3, 3.4e-3, 40):  # sweep the pillar away from the top down
        drill.drill([5e-3, 5e-3, zc])
    assert drill.occupancy("cortical_bone")[20:30, 20:30, 16:].sum() == 0  # the pillar is gone
    drill.refresh()
    ref = rebuilt(an, drill)
    P = an.voxel_to_world(np.indices(shape).reshape(3, -1).T)
    a = sdf.distances_batch(P)
    b = ref.distances_batch(P)
    assert np.abs(a - b).max() < 1e-6
    # far from the pillar's former place the cortical distance grew by more than a millimetre
    p = np.array([[5e-3, 5e-3, 8e-3]])
    assert sdf.distances_batch(p)[0, 3] > 2.5e-3 and ref.distances_batch(p)[0, 3] == pytest.approx(
        sdf.distances_batch(p)[0, 3]
    )


def test_fields_of_another_anatomy_are_refused(anatomy):
    from forcectl.config import Structure
    from forcectl.errors import ConfigError

    other = Anatomy.from_spacing(
        np.ones((4, 4, 4), dtype=np.int16), (H, H, H), StructureTable((Structure("b", "bone", 0.0, 1.3),)), {"b": 1}
    )
    with pytest.raises(ConfigError, match="fields"):
        BurrDrilling(anatomy, SignedDistanceField.build(other))


def test_voxels_in_a_bone_and_a_critical_structure_are_never_removed(anatomy):
    values = dict(LABELS)
    values["cortical_bone"] = (LABELS["cortical_bone"], LABELS["facial_nerve"])  # the nerve is also "cortical"
    an = Anatomy.from_spacing(anatomy.labels, (H, H, H), StructureTable.default(), values)
    sdf = SignedDistanceField.build(an)
    drill = BurrDrilling(an, sdf, burr_radius=1e-3)
    top = (an.shape[2] - 10) * H
    c = np.array([6.03e-3, 6.11e-3, top - 2.2e-3])
    res = drill.drill(c)
    nerve = an.labels == LABELS["facial_nerve"]
    assert res.new_injury_voxels > 0 and not (drill.removed_mask & nerve).any()
    occ = drill.occupancy("cortical_bone")
    assert occ[nerve].all()  # still part of the (never drilled) cortical occupancy
    drill.refresh()
    ref = rebuilt(an, drill)
    P = an.voxel_to_world(np.argwhere(footprint_reference(an, c, 2e-3).reshape(an.shape)))
    np.testing.assert_allclose(sdf.distances_batch(P), ref.distances_batch(P), atol=1e-6)
