"""The compiled per-tick path: kernels against NumPy/SciPy references, the unchecked entry point, copies."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest
import scipy.ndimage as ndi

from forcectl.twin.drilling import BurrDrilling
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.sdf import SignedDistanceField
from forcectl.twin.twin import _STATE_FIELDS, DigitalTwin, TwinState


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom(seed=0)


def drilling_path(n, seed=0):
    rng = np.random.default_rng(seed)
    c = np.array([-4e-3, -3e-3, 0.6e-3])
    v = np.array([0.004, 0.002, -0.0015])  # m/s, at 500 Hz
    out = []
    for _ in range(n):
        out.append(c.copy())
        c = c + v * 0.002 + rng.normal(0.0, 2e-6, 3)
    return np.array(out)


def test_queries_match_scipy_trilinear_on_full_volume_fields(phantom):
    sdf = SignedDistanceField.build(phantom)
    full = []
    for idx in range(sdf.n_structures):
        vol = np.full(phantom.shape, sdf.band, dtype=np.float32)
        lo, hi = sdf.box(idx)
        vol[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))] = sdf.field(idx)
        full.append(vol)
    rng = np.random.default_rng(1)
    lo, hi = phantom.bounds()
    P = rng.uniform(lo + 2e-3, hi - 2e-3, size=(200, 3))
    U = phantom.world_to_voxel(P)
    ref = np.stack([ndi.map_coordinates(f, U.T, order=1, mode="nearest") for f in full], axis=1).astype(np.float64)
    clamp = np.array([np.float32(b) * (1 - 1e-6) for b in sdf.bands])
    ref = np.where(ref >= clamp, sdf.band, ref)
    np.testing.assert_allclose(sdf.distances_batch(P), ref, atol=1e-9)
    for p, r in zip(P[:20], ref[:20], strict=True):
        np.testing.assert_allclose(sdf.distances(p), r, atol=1e-9)
        d, n, g = sdf.distances_and_closest_normal(p)
        assert n == int(np.argmin(d)) and d == sdf.distances(p).tolist()
        _, g2 = sdf.distance_and_gradient(p, n)
        np.testing.assert_array_equal(g, g2)


def test_update_unchecked_equals_update(phantom):
    a = DigitalTwin(phantom, refresh_rate_hz=10.0)
    b = copy.deepcopy(a, memo={id(phantom): phantom})
    for k, p in enumerate(drilling_path(400)):
        sa = a.update(p, 0.5, k * 0.002)
        sb = b.update_unchecked(float(p[0]), float(p[1]), float(p[2]), 0.5, k * 0.002)
        np.testing.assert_array_equal(sa.distances, sb.distances)
        np.testing.assert_array_equal(sa.normal, sb.normal)
        assert (sa.contacts, sa.removed_voxels, sa.fields_refreshed, sa.classification) == (
            sb.contacts,
            sb.removed_voxels,
            sb.fields_refreshed,
            sb.classification,
        )
    assert sa.removed_volume_mm3 == sb.removed_volume_mm3 and sum(sa.removed_volume_mm3.values()) > 0
    np.testing.assert_array_equal(a.burr.removed_mask, b.burr.removed_mask)


def test_state_is_a_complete_read_only_twin_state(phantom):
    twin = DigitalTwin(phantom)
    s = twin.update([0.0, 0.0, 0.5e-3], 1.0, 0.0)
    assert isinstance(s, TwinState)
    assert set(vars(s)) == {f.name for f in dataclasses.fields(TwinState)} == set(_STATE_FIELDS)
    for a in (s.distances, s.tip_patient, s.normal):
        assert not a.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t = 1.0  # type: ignore[misc]
    back = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(back.distances, s.distances)
    assert back.injury_voxels == s.injury_voxels and dict(back.removed_volume_mm3) == dict(s.removed_volume_mm3)


def test_fields_and_drilling_survive_pickling_and_deepcopy_as_independent_copies(phantom):
    sdf = SignedDistanceField.build(phantom)
    drill = BurrDrilling(phantom, sdf)
    clone = copy.deepcopy(drill, memo={id(phantom): phantom})
    for p in drilling_path(100):
        clone.drill(p)
    clone.refresh()
    assert clone.removed_voxels.sum() > 0 and clone.removed_voxels.sum() == clone.removed_mask.sum()
    assert drill.removed_voxels.sum() == 0 and not drill.removed_mask.any()
    q = [-4e-3, -3e-3, 0.4e-3]
    assert clone.fields.distances(q)[3] > sdf.distances(q)[3]
    back = pickle.loads(pickle.dumps(clone.fields))
    np.testing.assert_array_equal(back.distances(q), clone.fields.distances(q))
    back._buf[:] = 0.0  # its own buffer
    assert clone.fields.distances(q)[3] != 0.0
