"""The band-limited refresh kernel (distance_transform.region_signed_distance) against full transforms, and the refresh against a rebuild."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi

from forcectl.twin.distance_transform import region_signed_distance, signed_distance, window
from forcectl.twin.drilling import BurrDrilling
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.sdf import SignedDistanceField

H = 0.2e-3


def scipy_reference(occ, h, band):
    """Straightforward signed distance: exact EDT of each label, moved half a voxel to the faces, clamped."""
    inside = occ != 0
    d = np.where(inside, ndi.distance_transform_edt(inside), ndi.distance_transform_edt(~inside))
    phi = np.where(inside, -(d * h - 0.5 * h), d * h - 0.5 * h)
    return np.clip(phi, -band, band)


@pytest.mark.parametrize("seed", range(6))
def test_region_kernel_equals_full_transform_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(s) for s in rng.integers(12, 40, size=3))
    # blobs of varying density so that both labels have long runs and isolated voxels
    noise = ndi.gaussian_filter(rng.standard_normal(shape), sigma=rng.uniform(0.5, 3.0))
    occ = (noise > rng.uniform(-0.3, 0.3) * noise.std()).astype(np.uint8)
    band = float(rng.choice([0.6e-3, 1.5e-3, 3e-3]))
    full = signed_distance(occ, (H, H, H), band)
    np.testing.assert_allclose(full, scipy_reference(occ, H, band), atol=1e-7)
    p = window(band, H)
    for _ in range(5):
        lo = [int(rng.integers(0, s)) for s in shape]
        hi = [int(rng.integers(a + 1, s + 1)) for a, s in zip(lo, shape, strict=True)]
        dst = np.full(shape, np.nan, dtype=np.float32)
        region_signed_distance(occ, 1, *lo, *hi, p, H, band, dst, *lo)
        sl = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
        np.testing.assert_array_equal(dst[sl], full[sl])
        assert np.isnan(np.delete(dst.reshape(-1), np.flatnonzero(~np.isnan(dst.reshape(-1))))).all()


def test_region_kernel_reads_a_label_of_a_strided_view():
    rng = np.random.default_rng(7)
    sid = rng.integers(0, 3, size=(30, 26, 22)).astype(np.uint8)
    sid = ndi.median_filter(sid, size=3)
    band = 1.5e-3
    full = signed_distance(sid == 2, (H, H, H), band)
    view = sid[:, ::1, :]  # the kernel only reads; any strides
    dst = np.zeros((10, 9, 8), dtype=np.float32)
    region_signed_distance(view, 2, 10, 8, 7, 20, 17, 15, window(band, H), H, band, dst, 0, 0, 0)
    np.testing.assert_array_equal(dst, full[10:20, 8:17, 7:15])


def test_window_clamps_every_capped_distance():
    for band in (0.5e-3, 1.5e-3, 1.6e-3, 3e-3):
        for h in (0.1e-3, 0.2e-3, 0.3e-3):
            p = window(band, h)
            assert np.sqrt(p * p + 1) * h - 0.5 * h > band  # capped values clamp
            assert (p - 1) * h - 0.5 * h < band  # and p is the smallest such window (no wasted work)


def test_refresh_after_drilling_equals_a_full_rebuild_exactly():
    an = temporal_bone_phantom(seed=0)
    bands = [3e-3, 3e-3, 3e-3, 1.5e-3, 1.5e-3]
    sdf = SignedDistanceField.build(an, bands)
    drill = BurrDrilling(an, sdf, burr_radius=1e-3)
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.0, -0.3e-3])
    for _ in range(6):
        for _ in range(40):
            c = c + rng.normal(0.0, 0.06e-3, size=3) + np.array([0.0, 0.0, -0.01e-3])
            drill.drill(c)
        assert drill.refresh() >= 1
    ref = SignedDistanceField.build(an, bands, occupancies=[drill.occupancy(n) for n in an.structures.names])
    for idx in range(5):
        (lo, hi), (rlo, rhi) = sdf.box(idx), ref.box(idx)
        a0 = np.maximum(lo, rlo)
        a1 = np.minimum(hi, rhi)
        mine = sdf.field(idx)[tuple(slice(a - b, c - b) for a, b, c in zip(a0, lo, a1, strict=True))]
        theirs = ref.field(idx)[tuple(slice(a - b, c - b) for a, b, c in zip(a0, rlo, a1, strict=True))]
        np.testing.assert_array_equal(mine, theirs)


def test_refresh_beyond_the_kernels_window_falls_back_to_edt_exactly():
    """A band of more than MAX_WINDOW voxels (here 0.02 mm voxels, 3 mm band): edt over the region, same result."""
    from forcectl.config import StructureTable
    from forcectl.twin.anatomy import Anatomy
    from forcectl.twin.distance_transform import MAX_WINDOW

    h = 0.02e-3
    names = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")
    labels_of = {name: i + 1 for i, name in enumerate(names)}
    shape = (40, 36, 30)
    lab = np.zeros(shape, dtype=np.int16)
    lab[:, :, :20] = labels_of["trabecular_bone"]
    lab[:, :, 14:20] = labels_of["cortical_bone"]
    lab[30:, 30:, :4] = labels_of["facial_nerve"]
    lab[:4, :4, :4] = labels_of["tegmen"]
    lab[:4, 30:, :4] = labels_of["sigmoid_sinus"]
    an = Anatomy.from_spacing(lab, (h, h, h), StructureTable.default(), labels_of)
    bands = [3e-3] * 5
    assert window(3e-3, h) > MAX_WINDOW
    sdf = SignedDistanceField.build(an, bands)
    drill = BurrDrilling(an, sdf, burr_radius=0.1e-3)
    for x in np.linspace(0.2e-3, 0.5e-3, 10):
        drill.drill([x, 0.3e-3, 0.39e-3])
    assert drill.refresh() >= 1
    ref = SignedDistanceField.build(an, bands, occupancies=[drill.occupancy(n) for n in names])
    np.testing.assert_array_equal(sdf.field(3), ref.field(3))


def test_compiled_refresh_is_the_python_path_bit_for_bit():
    """refresh_fields (one call for the exclusive bone fields) writes what the per-field Python path writes."""
    import copy

    from forcectl._records import records
    from forcectl.twin.refresh_kernel import REFRESH_DTYPE

    an = temporal_bone_phantom(seed=0)
    bands = [3e-3, 3e-3, 3e-3, 1.5e-3, 1.5e-3]
    fast = BurrDrilling(an, SignedDistanceField.build(an, bands), burr_radius=1e-3)
    plan = records(fast.refresh_plan, REFRESH_DTYPE)
    bone = [i for i, st in enumerate(an.structures) if not st.is_critical]
    assert plan["compiled"][bone].all()  # the phantom's bone fields take the compiled call
    general = copy.deepcopy(fast)
    records(general.refresh_plan, REFRESH_DTYPE)["compiled"] = False  # every field through the Python path
    rng = np.random.default_rng(4)
    c = np.array([0.0, 0.0, -0.3e-3])
    for _ in range(8):
        for _ in range(25):
            c = c + rng.normal(0.0, 0.08e-3, size=3) + np.array([0.0, 0.0, -0.01e-3])
            fast.drill(c)
            general.drill(c)
        dirty = [i for i in range(5) if fast.dirty_box(i) is not None]
        assert dirty and [general.dirty_box(i) for i in dirty] == [fast.dirty_box(i) for i in dirty]
        assert fast.refresh() == general.refresh() == len(dirty)
        assert not fast.dirty and not general.dirty
        for idx in range(5):
            assert fast.fields.field(idx).tobytes() == general.fields.field(idx).tobytes()
    assert fast.refresh() == 0  # nothing dirty: nothing refreshed


def test_a_drilling_model_loads_its_compiled_refresh_before_the_first_refresh():
    """Constructing BurrDrilling loads refresh_fields (a fresh process): a session's first refresh does not load it."""
    import os
    import subprocess
    import sys

    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        pytest.skip("no compiled kernels to load")
    code = (
        "from forcectl.twin.refresh_kernel import refresh_fields\n"
        "from forcectl.twin.phantom import temporal_bone_phantom\n"
        "from forcectl.twin.sdf import SignedDistanceField\n"
        "from forcectl.twin.drilling import BurrDrilling\n"
        "an = temporal_bone_phantom(seed=0)\n"
        "fields = SignedDistanceField.build(an, 1.5e-3)\n"
        "before = len(refresh_fields.overloads)\n"
        "BurrDrilling(an, fields, burr_radius=1e-3)\n"
        "print(before, len(refresh_fields.overloads))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=os.environ)
    assert out.stdout.split() == ["0", "1"]
