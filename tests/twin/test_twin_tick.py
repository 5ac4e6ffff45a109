"""The compiled per-tick path: kernels against NumPy/SciPy references, the unchecked entry point, copies."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest
import scipy.ndimage as ndi

import forcectl.twin.twin as twin_module
from forcectl.classifier import StructureClassifier
from forcectl.twin.drilling import BurrDrilling
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.sdf import DEFAULT_BAND_MARGIN, SignedDistanceField
from forcectl.twin.twin import DigitalTwin, TwinState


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


def _same_states(sa, sb):
    np.testing.assert_array_equal(sa.distances, sb.distances)
    np.testing.assert_array_equal(sa.normal, sb.normal)
    np.testing.assert_array_equal(sa.tip_patient, sb.tip_patient)
    assert (sa.contacts, sa.removed_voxels, sa.fields_refreshed, sa.classification) == (
        sb.contacts,
        sb.removed_voxels,
        sb.fields_refreshed,
        sb.classification,
    )
    assert sa.removed_volume_mm3 == sb.removed_volume_mm3 and sa.injury_voxels == sb.injury_voxels


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copy_made_mid_drilling_behaves_identically_and_independently(phantom, how):
    """No views to re-point: a deep copy or a pickle of a drilling twin carries its whole state."""
    a = DigitalTwin(phantom, refresh_rate_hz=10.0)
    path = drilling_path(600)
    for k in range(300):
        a.update(path[k], 0.5, k * 0.002)
    assert a.burr.dirty or a.burr.removed_voxels.sum() > 0
    b = copy.deepcopy(a) if how == "deepcopy" else pickle.loads(pickle.dumps(a))
    n_refreshed = n_removing = 0
    for k in range(300, 600):
        sa = a.update(path[k], 0.5, k * 0.002)
        sb = b.update(path[k], 0.5, k * 0.002)
        _same_states(sa, sb)
        n_refreshed += sa.fields_refreshed
        n_removing += sa.removed_voxels > 0
    assert n_refreshed >= 3 and n_removing > 50
    np.testing.assert_array_equal(a.burr.removed_mask, b.burr.removed_mask)
    np.testing.assert_array_equal(a.fields.distances_batch(path), b.fields.distances_batch(path))
    # independent: drilling the copy deeper leaves the original's bone, fields and counts alone
    removed = a.burr.removed_voxels.copy()
    before = a.fields.distances_batch(path)
    deeper = path[-1] + np.array([0.0, 0.0, -1e-3])
    for k in range(50):
        b.update(deeper + [1e-5 * k, 0.0, 0.0], 0.5, 2.0 + k * 0.002)
    b.refresh(3.0)
    assert b.burr.removed_voxels.sum() > removed.sum()
    np.testing.assert_array_equal(a.burr.removed_voxels, removed)
    np.testing.assert_array_equal(a.fields.distances_batch(path), before)
    assert a.update(path[-1], 0.5, 2.0).removed_voxels == 0  # the original's bone there is already gone


def test_state_is_a_complete_read_only_twin_state(phantom):
    twin = DigitalTwin(phantom)
    s = twin.update([0.0, 0.0, 0.5e-3], 1.0, 0.0)
    assert isinstance(s, TwinState)
    assert set(vars(s)) == {f.name for f in dataclasses.fields(TwinState)}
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
    back.kernel_state.values[:] = 0.0  # its own values
    assert clone.fields.distances(q)[3] != 0.0


def _rigid(angle, axis, t):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = t
    return T


def test_fused_tick_matches_its_parts_called_separately(phantom):
    """The compiled tick against the fields' distances, BurrDrilling and StructureClassifier.classify."""
    T = _rigid(0.4, [0.2, -0.3, 1.0], [0.03, -0.01, 0.02])
    r, rate = 1e-3, 10.0
    twin = DigitalTwin(phantom, registration=T, burr_radius=r, refresh_rate_hz=rate)
    # the same parts, built and called one by one
    bands = [max(float(m), 0.0) + r + DEFAULT_BAND_MARGIN for m in phantom.structures.margins]
    fields = SignedDistanceField.build(phantom, bands, burr_radius=r)
    burr = BurrDrilling(phantom, fields, burr_radius=r)
    classifier = StructureClassifier(phantom.structures, 0.3)
    Tinv = np.linalg.inv(T)
    path = drilling_path(300)
    path = np.vstack([np.array([[-4e-3, -3e-3, 4e-3]]) + np.arange(20)[:, None] * [1e-4, 0, 0], path])
    last_refresh = -np.inf
    n_contact = n_refresh = n_operating = 0
    for k, p in enumerate(path):
        t = k * 0.002
        drill_on = k % 7 != 3  # some ticks probe only
        F = 0.1 if k % 11 == 5 else 0.6  # some below the contact threshold
        base = (Tinv @ np.append(p, 1.0))[:3]
        s = twin.update(base, F, t, drill_on=drill_on)
        # reference: transform, raw distances, footprint, refresh when due and dirty, burr surface, classify
        q = (T @ np.append(base, 1.0))[:3]
        np.testing.assert_allclose(s.tip_patient, q, rtol=0, atol=1e-15)
        np.testing.assert_allclose(twin.base_to_patient(base), q, rtol=0, atol=1e-15)
        q = np.array(s.tip_patient)  # the same point to the last bit (the sum order differs from T @ x)
        c = burr.drill(q) if drill_on else burr.contact(q)
        refreshed = t - last_refresh >= 1.0 / rate and burr.dirty
        if refreshed:
            burr.refresh()
            last_refresh = t
        d = fields.distances(q) - r
        for i in c.structures:
            d[i] = min(d[i], 0.0)
        cls = classifier.classify(d, F)
        np.testing.assert_array_equal(s.distances, d)
        assert s.classification == cls
        assert (s.closest, s.operating, s.closest_distance) == (cls.closest_name, cls.name, cls.closest_distance)
        assert s.contacts == tuple(twin.names[i] for i in c.structures)
        assert (s.removed_voxels, s.fields_refreshed) == (c.removed_voxels, refreshed)
        _, g = fields.distance_and_gradient(q, cls.closest_index)
        np.testing.assert_allclose(s.normal, g, rtol=0, atol=1e-12)
        n_contact += s.in_contact
        n_refresh += refreshed
        n_operating += cls.name is not None
    assert n_contact > 100 and n_refresh >= 3 and n_operating > 100
    np.testing.assert_array_equal(twin.burr.removed_mask, burr.removed_mask)
    assert twin.burr.injury_voxels() == burr.injury_voxels()


def test_only_ticks_that_refresh_the_fields_leave_the_fused_kernel(phantom, monkeypatch):
    """Finish and classification run from Python only on a tick that refreshes; every other tick is fused."""
    calls = {"finish": 0, "classify": 0}

    def counting(name, f):
        def g(*args):
            calls[name] += 1
            return f(*args)

        return g

    # the kernel bound the compiled originals; only the Python-level fallback sees these
    monkeypatch.setattr(twin_module, "finish_distances", counting("finish", twin_module.finish_distances))
    monkeypatch.setattr(twin_module, "classify_distances", counting("classify", twin_module.classify_distances))
    twin = DigitalTwin(phantom, refresh_rate_hz=50.0)
    # free space for 1 s at 500 Hz (the refresh period passes 50 times, nothing is dirty), drill on and off
    for k in range(500):
        s = twin.update([0.0, 0.0, 1.5e-3 + 1e-6 * (k % 5)], 0.5, k * 0.002, drill_on=k % 2 == 0)
        assert not s.in_contact and not s.fields_refreshed
    assert calls == {"finish": 0, "classify": 0} and twin._unfused_ticks == 0
    # drilling: exactly the refreshing ticks take the Python path
    n_refreshed = 0
    for k, p in enumerate(drilling_path(200)):
        n_refreshed += twin.update(p, 0.5, 1.0 + k * 0.002).fields_refreshed
    assert n_refreshed >= 3
    assert calls == {"finish": n_refreshed, "classify": n_refreshed} and twin._unfused_ticks == n_refreshed
    # free space again: the removal left over from the drilling is refreshed once, then every tick is fused
    late = [twin.update([0.0, 0.0, 1.5e-3], 0.5, 2.0 + k * 0.002).fields_refreshed for k in range(100)]
    assert late == [True] + [False] * 99
    assert calls["classify"] == n_refreshed + 1 == twin._unfused_ticks


def test_interpreted_twin_agrees_with_the_compiled_one():
    """NUMBA_DISABLE_JIT=1 runs the record kernels as NumPy code: the same distances, contacts, removal, refreshes."""
    import os
    import subprocess
    import sys
    import textwrap
    from pathlib import Path

    code = textwrap.dedent(
        """
        import sys
        import numpy as np
        from forcectl.config import StructureTable
        from forcectl.twin.anatomy import Anatomy
        from forcectl.twin.twin import DigitalTwin
        H = 0.25e-3  # a small block (bone below z = 4 mm, a nerve rod inside): the fields build in Python too
        names = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")
        labels = {name: i + 1 for i, name in enumerate(names)}
        x, y, z = np.indices((28, 24, 24)).transpose(1, 2, 3, 0).T * H
        x, y, z = x.T, y.T, z.T
        lab = np.zeros((28, 24, 24), dtype=np.int16)
        lab[z <= 4e-3] = labels["trabecular_bone"]
        lab[(z <= 4e-3) & (z > 3e-3)] = labels["cortical_bone"]
        lab[np.hypot(x - 3.5e-3, z - 2e-3) < 0.5e-3] = labels["facial_nerve"]
        lab[(z < 1.2e-3) & (x > 5e-3)] = labels["tegmen"]
        lab[np.hypot(y - 4e-3, z - 1.5e-3) < 0.4e-3] = labels["sigmoid_sinus"]
        anatomy = Anatomy.from_spacing(lab, (H, H, H), StructureTable.default(), labels)
        twin = DigitalTwin(anatomy, refresh_rate_hz=25.0, burr_radius=0.6e-3)
        rows = []
        for k in range(60):
            p = np.array([2e-3 + 4e-5 * k, 2.5e-3 + 1e-5 * k, 4.5e-3 - 3e-5 * k])
            s = twin.update(p, 0.1 if k % 9 == 4 else 0.6, k * 0.01, drill_on=k % 5 != 2)
            rows.append(np.concatenate([s.distances, s.normal, s.tip_patient,
                [s.removed_voxels, s.fields_refreshed, len(s.contacts), s.classification.closest_index,
                 -1 if s.classification.operating_index is None else s.classification.operating_index]]))
        q = twin.query([3e-3, 3e-3, 3.8e-3], 0.5)
        rows.append(np.concatenate([q.distances, q.normal, q.tip_patient, [0, 0, len(q.contacts), 0, 0]]))
        rows.append(np.concatenate([twin.burr.removed_voxels, twin.burr.injury_counts,
                                    np.zeros(len(rows[0]) - 2 * len(twin.names))]))
        np.save(sys.argv[1], np.array(rows))
        """
    )
    root = Path(__file__).resolve().parents[2]
    out = {}
    for mode in ("0", "1"):
        path = Path(os.environ.get("TMPDIR", "/tmp")) / f"twin_interp_{os.getpid()}_{mode}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=mode, PYTHONPATH=str(root))
        subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, cwd=root, timeout=600)
        out[mode] = np.load(path)
        path.unlink()
    assert out["0"][:, -5].sum() > 0 and out["0"][:, -4].sum() >= 2  # it drilled and refreshed
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-9, atol=1e-12)
