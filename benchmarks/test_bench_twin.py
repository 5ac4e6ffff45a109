"""Digital-twin benchmarks: field queries, field builds, burr removal, dirty refresh, the per-tick update.

Run: python -m pytest benchmarks/test_bench_twin.py --benchmark-enable -q
(FORCECTL_BENCH_LARGE=1 adds the 512 x 512 x 505 build). With benchmarks disabled
(the default) every test runs once on small inputs as a plain test.
"""

from __future__ import annotations

import os
import resource

import numpy as np
import pytest
import scipy.ndimage as ndi

from forcectl._records import records
from forcectl.twin.burr_kernel import BURR_STRUCTURE_DTYPE
from forcectl.twin.distance_transform import signed_distance
from forcectl.twin.drilling import BurrDrilling
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.refresh_kernel import REFRESH_DTYPE
from forcectl.twin.sdf import SignedDistanceField, structure_bands
from forcectl.twin.twin import DigitalTwin

LARGE = os.environ.get("FORCECTL_BENCH_LARGE") == "1"


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom(seed=0)  # 120 x 120 x 80 voxels of 0.2 mm


@pytest.fixture(scope="module")
def fields(phantom):
    return SignedDistanceField.build(phantom)


def query_points(phantom, n=64, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = phantom.bounds()
    return rng.uniform(lo + 2e-3, hi - 2e-3, size=(n, 3))


# -- one query: distances to the five structures + gradient of the closest --------------
def test_query_fused(benchmark, phantom, fields):
    P = query_points(phantom)
    it = iter(range(10**9))

    def run():
        return fields.distances_and_closest_normal(P[next(it) % len(P)])

    d, n, g = benchmark(run)
    assert len(d) == 5 and 0 <= n < 5


def test_query_baseline_map_coordinates(benchmark, phantom, fields):
    """Baseline: scipy.ndimage.map_coordinates (order 1) per structure on full-volume fields + gradient."""
    full = []
    for idx in range(fields.n_structures):
        vol = np.full(phantom.shape, fields.band, dtype=np.float32)
        (lo, hi) = fields.box(idx)
        vol[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))] = fields.field(idx)
        full.append(vol)
    P = query_points(phantom)
    U = phantom.world_to_voxel(P)
    it = iter(range(10**9))
    steps = np.vstack([np.eye(3), -np.eye(3)]) * 0.5

    def run():
        u = U[next(it) % len(U)]
        d = [float(ndi.map_coordinates(f, u[:, None], order=1, mode="nearest")[0]) for f in full]
        n = int(np.argmin(d))
        g = ndi.map_coordinates(full[n], (u + steps).T, order=1, mode="nearest")
        return d, n, (g[:3] - g[3:]) / phantom.spacing

    d, n, _ = benchmark(run)
    assert len(d) == 5
    # the baseline computes the same distances as the fused query
    u = U[0]
    ref = fields.distances(phantom.voxel_to_world(u))
    base = [float(ndi.map_coordinates(f, u[:, None], order=1, mode="nearest")[0]) for f in full]
    np.testing.assert_allclose(base, ref, atol=1e-6)


# -- the per-tick twin update without removal ----------------------------------------------
@pytest.fixture(scope="module")
def twin(phantom):
    return DigitalTwin(phantom)


def test_update_free_space(benchmark, twin):
    t = iter(np.arange(0, 1e6, 0.002))
    state = benchmark(lambda: twin.update([0.0, 0.0, 1.5e-3], 0.5, next(t), drill_on=False))
    assert not state.in_contact


def test_update_in_contact_drill_off(benchmark, twin):
    t = iter(np.arange(1e6, 2e6, 0.002))
    state = benchmark(lambda: twin.update([0.0, 0.0, 0.5e-3], 0.5, next(t), drill_on=False))
    assert state.in_contact and state.removed_voxels == 0


def test_query_free_space(benchmark, twin):
    state = benchmark(lambda: twin.query([0.0, 0.0, 4e-3], 0.5))
    assert not state.in_contact


def session_path(n=2500, seed=0):
    """A burr entering the bone block obliquely at 4.6 mm/s, one point per 500 Hz tick (5 s)."""
    rng = np.random.default_rng(seed)
    c = np.array([-4e-3, -3e-3, 0.6e-3])
    v = np.array([0.004, 0.002, -0.0015])
    out = []
    for _ in range(n):
        out.append(c.copy())
        c = c + v * 0.002 + rng.normal(0.0, 2e-6, 3)
    return np.array(out)


def test_update_drilling_with_10hz_refresh(benchmark, phantom):
    """Mean per update over a 5 s drilling path at 500 Hz, the 10 Hz bone-field refresh included."""
    P = session_path(2500 if not benchmark.disabled else 100)

    def setup():
        return (DigitalTwin(phantom, refresh_rate_hz=10.0),), {}

    def run(twin):
        for k in range(len(P)):
            twin.update(P[k], 0.5, k * 0.002)
        return twin

    twin = benchmark.pedantic(run, setup=setup, rounds=5 if not benchmark.disabled else 1, iterations=1)
    benchmark.extra_info["updates_per_round"] = len(P)
    assert twin.burr.removed_voxels.sum() > 0


# -- one burr removal step -------------------------------------------------------------------
def drilling_path(phantom, n=16000):
    """A raster of burr centres 0.05 mm apart in the bone block: 8 rows 2.5 mm apart at 5 depths."""
    k = np.arange(n)
    x = -10e-3 + (k % 400) * 0.05e-3
    row = k // 400
    y = -9e-3 + (row % 8) * 2.5e-3
    z = -1.5e-3 - (row // 8) * 2.5e-3
    return np.column_stack([x, y, z])


def test_burr_removal_step(benchmark, phantom):
    sdf = SignedDistanceField.build(phantom)
    drill = BurrDrilling(phantom, sdf, burr_radius=1e-3)
    path = drilling_path(phantom)
    it = iter(range(10**9))
    benchmark(lambda: drill.drill(path[next(it) % len(path)]))
    assert drill.removed_voxels.sum() > 0


def test_burr_removal_baseline_bruteforce(benchmark, phantom):
    """Baseline: the footprint from a fresh mesh of the burr's voxel box every step (no stencil)."""
    labels = phantom.labels
    removed = np.zeros(phantom.shape, dtype=bool)
    bone_vals = list(phantom.label_values["cortical_bone"]) + list(phantom.label_values["trabecular_bone"])
    path = drilling_path(phantom)
    it = iter(range(10**9))
    r = 1e-3

    def step():
        c = path[next(it) % len(path)]
        u = phantom.world_to_voxel(c)
        lo = np.maximum(np.floor(u - r / phantom.spacing).astype(int), 0)
        hi = np.minimum(np.ceil(u + r / phantom.spacing).astype(int) + 1, phantom.shape)
        ijk = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi, strict=True)], indexing="ij"), -1)
        X = phantom.voxel_to_world(ijk.reshape(-1, 3))
        inside = np.linalg.norm(X - c, axis=1) <= r
        sel = tuple(ijk.reshape(-1, 3)[inside].T)
        bone = np.isin(labels[sel], bone_vals) & ~removed[sel]
        removed[tuple(np.array(sel)[:, bone])] = True
        return int(bone.sum())

    benchmark(step)


# -- dirty refresh after a 1 mm stroke -----------------------------------------------------
def _refresh_after_strokes(benchmark, phantom, band, stroke=1e-3, python_path=False):
    sdf = SignedDistanceField.build(phantom, band)
    drill = BurrDrilling(phantom, sdf, burr_radius=1e-3)
    if python_path:  # every field through the per-field Python path the compiled refresh replaces
        records(drill.refresh_plan, REFRESH_DTYPE)["compiled"] = False
    starts = iter(range(10**6))

    def setup():
        k = next(starts)
        x0 = -9e-3 + (k % 9) * 2e-3
        y0 = -9e-3 + ((k // 9) % 9) * 2e-3
        z0 = -0.5e-3 - (k // 81) * 1.5e-3
        for s in np.linspace(0.0, stroke, 21):  # 1 mm stroke: 0.05 mm per physics tick
            drill.drill([x0 + s, y0, z0])
        return (), {}

    n = benchmark.pedantic(drill.refresh, setup=setup, rounds=30 if not benchmark.disabled else 1, iterations=1)
    assert n >= 1 and not drill.dirty


def test_dirty_refresh_after_1mm_stroke(benchmark, phantom):
    """One band (3 mm) for every field."""
    _refresh_after_strokes(benchmark, phantom, None)


def test_dirty_refresh_after_1mm_stroke_structure_bands(benchmark, phantom):
    """Per-structure bands as the DigitalTwin uses them (bone 1.5 mm)."""
    _refresh_after_strokes(benchmark, phantom, structure_bands(phantom, 1e-3))


def test_dirty_refresh_after_short_stroke(benchmark, phantom):
    """A 0.1 mm stroke (what a 50 Hz refresh sees of a novice's feed), per-structure bands: the compiled call."""
    _refresh_after_strokes(benchmark, phantom, structure_bands(phantom, 1e-3), stroke=0.1e-3)


def test_dirty_refresh_after_short_stroke_baseline_python_path(benchmark, phantom):
    """Baseline: the same refresh through the per-field Python path (the plan's ``compiled`` cleared)."""
    _refresh_after_strokes(benchmark, phantom, structure_bands(phantom, 1e-3), stroke=0.1e-3, python_path=True)


def test_dirty_refresh_baseline_edt_compute_box(benchmark, phantom):
    """Baseline: the former refresh, edt over the compute box (dirty box grown by two bands) per dirty field."""
    bands = structure_bands(phantom, 1e-3)
    sdf = SignedDistanceField.build(phantom, bands)
    drill = BurrDrilling(phantom, sdf, burr_radius=1e-3)
    starts = iter(range(10**6))
    sp = phantom.spacing
    sh = phantom.shape
    scratch = [sdf.field(i).copy() for i in range(sdf.n_structures)]

    def setup():
        k = next(starts)
        x0 = -9e-3 + (k % 9) * 2e-3
        y0 = -9e-3 + ((k // 9) % 9) * 2e-3
        z0 = -0.5e-3 - (k // 81) * 1.5e-3
        for s in np.linspace(0.0, 1e-3, 21):
            drill.drill([x0 + s, y0, z0])
        return (), {}

    def refresh_by_edt():
        n = 0
        for idx in range(sdf.n_structures):
            box = drill.dirty_box(idx)
            if box is None:
                continue
            pad = np.ceil((bands[idx] + 0.5 * sp.max()) / sp - 1e-9).astype(int)
            r_lo = np.maximum(np.array(box[0]) - pad, 0)
            r_hi = np.minimum(np.array(box[1]) + pad, sh)
            c_lo = np.maximum(r_lo - pad, 0)
            c_hi = np.minimum(r_hi + pad, sh)
            occ = drill.occupancy_box(idx, list(c_lo), list(c_hi))
            phi = signed_distance(occ, sp, bands[idx])
            f_lo, f_hi = sdf.box(idx)
            lo = np.maximum(r_lo, f_lo)
            hi = np.minimum(r_hi, f_hi)
            # written to a copy of the field (the write costs the same; the twin's fields stay as they are)
            scratch[idx][tuple(slice(a - b, c - b) for a, b, c in zip(lo, f_lo, hi, strict=True))] = phi[
                tuple(slice(a - b, c - b) for a, b, c in zip(lo, c_lo, hi, strict=True))
            ]
            n += 1
        # marked clean by hand (this baseline bypasses drill.refresh)
        records(drill.kernel_state.structures, BURR_STRUCTURE_DTYPE)["dirty"] = False
        return n

    n = benchmark.pedantic(refresh_by_edt, setup=setup, rounds=30 if not benchmark.disabled else 1, iterations=1)
    assert n >= 1


def test_dirty_refresh_baseline_full_rebuild(benchmark, phantom):
    """Baseline: rebuild every field from the current occupancy."""
    sdf = SignedDistanceField.build(phantom)
    drill = BurrDrilling(phantom, sdf, burr_radius=1e-3)
    for s in np.linspace(0.0, 1e-3, 21):
        drill.drill([s, 0.0, -0.5e-3])
    occ = [drill.occupancy(name) for name in phantom.structures.names]
    out = benchmark.pedantic(
        lambda: SignedDistanceField.build(phantom, occupancies=occ), rounds=3 if not benchmark.disabled else 1
    )
    assert out.n_structures == 5


# -- building all fields -----------------------------------------------------------------
def volume(benchmark, n_large=False):
    if n_large:
        return temporal_bone_phantom(seed=0, voxel_size=0.05e-3, size=(25.6e-3, 25.6e-3, 25.25e-3))  # 512x512x505
    if benchmark.disabled:
        return temporal_bone_phantom(seed=0, voxel_size=0.4e-3, size=(25.6e-3, 25.6e-3, 25.6e-3))  # 64^3
    return temporal_bone_phantom(seed=0, voxel_size=0.1e-3, size=(25.6e-3, 25.6e-3, 25.6e-3))  # 256^3


def scipy_signed_fields(an, band):
    out = []
    for name in an.structures.names:
        m = an.mask(name)
        d = ndi.distance_transform_edt(~m, sampling=an.spacing) - ndi.distance_transform_edt(m, sampling=an.spacing)
        out.append(np.clip(d, -band, band).astype(np.float32))
    return out


def test_build_all_fields_256(benchmark):
    an = volume(benchmark)
    out = benchmark.pedantic(lambda: SignedDistanceField.build(an), rounds=3 if not benchmark.disabled else 1)
    assert out.n_structures == 5
    benchmark.extra_info["shape"] = an.shape
    benchmark.extra_info["field_MB"] = out.nbytes / 1e6


def test_build_all_fields_256_baseline_scipy(benchmark):
    an = volume(benchmark)
    band = SignedDistanceField.build(an).band if benchmark.disabled else 3e-3
    out = benchmark.pedantic(lambda: scipy_signed_fields(an, band), rounds=1)
    assert len(out) == 5


@pytest.mark.skipif(not LARGE, reason="set FORCECTL_BENCH_LARGE=1 for the 512 x 512 x 505 volume")
def test_build_all_fields_512x512x505(benchmark):
    an = volume(benchmark, n_large=True)
    assert an.shape == (512, 512, 505)
    # ru_maxrss is the process high-water mark: it includes generating the phantom (~3.4 GB at this size);
    # the build alone from a loaded volume peaked at 1.9 GB (README, "Signed distance fields")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out = benchmark.pedantic(lambda: SignedDistanceField.build(an), rounds=1)
    benchmark.extra_info["peak_rss_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    benchmark.extra_info["peak_rss_before_build_GB"] = before / 1e6
    benchmark.extra_info["field_MB"] = out.nbytes / 1e6
    assert out.n_structures == 5


@pytest.mark.skipif(not LARGE, reason="set FORCECTL_BENCH_LARGE=1 for the 512 x 512 x 505 volume")
def test_build_one_field_512x512x505_baseline_scipy(benchmark):
    """Baseline for ONE structure only: scipy needs ~2.5 min and ~7.8 GB per signed field at this size."""
    an = volume(benchmark, n_large=True)
    m = an.mask("facial_nerve")

    def one():
        return ndi.distance_transform_edt(~m, sampling=an.spacing) - ndi.distance_transform_edt(m, sampling=an.spacing)

    out = benchmark.pedantic(one, rounds=1)
    benchmark.extra_info["peak_rss_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    assert out.shape == an.shape
