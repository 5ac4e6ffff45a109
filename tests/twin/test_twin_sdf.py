"""Signed distance fields against analytic shapes, interpolation, anisotropy, batch, clamping."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi

from forcectl.config import Structure, StructureTable
from forcectl.errors import AnatomyError, ConfigError, InputError
from forcectl.twin.anatomy import Anatomy
from forcectl.twin.distance_transform import signed_distance
from forcectl.twin.sdf import SignedDistanceField

H = 0.2e-3  # voxel size [m]


def one_structure_table(margin: float = 1.5e-3) -> StructureTable:
    return StructureTable((Structure("shape", "critical", margin, 0.8),))


def two_structure_table() -> StructureTable:
    return StructureTable((Structure("a", "critical", 1.5e-3, 0.8), Structure("b", "bone", 0.0, 1.3)))


def voxel_centres(shape, spacing, origin=(0.0, 0.0, 0.0)):
    idx = np.indices(shape).transpose(1, 2, 3, 0).astype(float)
    return idx * np.asarray(spacing) + np.asarray(origin)


def build_single(phi_true_fn, shape, spacing, origin=(0.0, 0.0, 0.0)):
    X = voxel_centres(shape, spacing, origin)
    labels = (phi_true_fn(X) <= 0).astype(np.int16)
    an = Anatomy.from_spacing(labels, spacing, one_structure_table(), {"shape": 1}, origin=origin)
    return an, SignedDistanceField.build(an)


def sphere(c, R):
    return lambda X: np.linalg.norm(X - np.asarray(c), axis=-1) - R


def slab(n, offset):
    n = np.asarray(n, dtype=float) / np.linalg.norm(n)
    return lambda X: X @ n - offset


def cylinder(c, axis, R):
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)

    def f(X):
        v = X - np.asarray(c)
        return np.linalg.norm(v - np.outer(v.reshape(-1, 3) @ a, a).reshape(v.shape), axis=-1) - R

    return f


# Medial axes (the ridge where the inside distance has a kink, trilinear interpolation of a cone tip is
# not within half a voxel): the sphere's centre and the cylinder's axis. Points within 3 voxels of
# them are left out of the accuracy test (documented in sdf.py).
MEDIAL_EXCLUSION = 3 * H

SHAPES = {
    "sphere": (sphere((4.03e-3, 3.97e-3, 4.11e-3), 2.1e-3), (42, 42, 42)),
    "slab": (slab((0.3, 0.2, 1.0), 4.05e-3), (50, 50, 44)),
    "cylinder": (cylinder((4.01e-3, 3.93e-3, 0.0), (0.1, 0.2, 1.0), 1.7e-3), (42, 42, 64)),
}


def sample_box(an, shape):
    """Sampling box [m]; for the cylinder (open through the volume ends) keep the ends a band away."""
    lo, hi = an.bounds()
    if shape == "cylinder":
        lo = lo + np.array([0.0, 0.0, 3.5e-3])
        hi = hi - np.array([0.0, 0.0, 3.5e-3])
    if shape == "slab":  # the plane leaves the volume through its sides
        lo = lo + np.array([3.5e-3, 3.5e-3, 0.0])
        hi = hi - np.array([3.5e-3, 3.5e-3, 0.0])
    return lo, hi


RADII = {"sphere": 2.1e-3, "cylinder": 1.7e-3, "slab": np.inf}


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_distance_within_half_voxel_in_band(shape):
    fn, dims = SHAPES[shape]
    an, sdf = build_single(fn, dims, (H, H, H))
    rng = np.random.default_rng(1)
    lo, hi = sample_box(an, shape)
    P = rng.uniform(lo, hi, size=(4000, 3))
    d_true = fn(P)
    keep = (np.abs(d_true) < sdf.band - 2 * H) & (d_true > -(RADII[shape] - MEDIAL_EXCLUSION))
    assert keep.sum() > 500
    err = np.abs(sdf.distances_batch(P[keep])[:, 0] - d_true[keep])
    assert err.max() <= 0.5 * H + 1e-9


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_gradient_is_unit_and_matches_normal(shape):
    fn, dims = SHAPES[shape]
    an, sdf = build_single(fn, dims, (H, H, H))
    rng = np.random.default_rng(2)
    lo, hi = sample_box(an, shape)
    P = rng.uniform(lo, hi, size=(3000, 3))
    d = fn(P)
    P = P[(d > 2 * H) & (d < sdf.band - 2 * H)][:200]  # outside, in the band
    assert len(P) > 50
    eps = 1e-7
    raw_err = []
    for p in P:
        _, g = sdf.distance_and_gradient(p, 0, normalize=False)
        raw_err.append(abs(np.linalg.norm(g) - 1.0))
        _, n = sdf.distance_and_gradient(p, 0)
        assert abs(np.linalg.norm(n) - 1.0) < 1e-12
        n_true = np.array([(fn(p + eps * e) - fn(p - eps * e)) / (2 * eps) for e in np.eye(3)])
        # the distance transform of a voxelised oblique surface is stair-stepped: its gradient
        # direction wobbles by up to ~20 degrees around the analytic normal
        assert np.dot(n, n_true) > np.cos(np.radians(25.0))
    # the interpolant's gradient magnitude is close to 1 almost everywhere in the band
    assert np.median(raw_err) < 2e-2
    assert np.percentile(raw_err, 90) < 0.06


def test_gradient_unit_within_1e2_for_slab_and_matches_finite_differences():
    fn = slab((0.0, 0.0, 1.0), 4.05e-3)
    an, sdf = build_single(fn, (30, 30, 44), (H, H, H))
    rng = np.random.default_rng(3)
    P = rng.uniform([1e-3, 1e-3, 4.8e-3], [4e-3, 4e-3, 6e-3], size=(200, 3))
    for p in P:
        d, g = sdf.distance_and_gradient(p, 0, normalize=False)
        assert abs(np.linalg.norm(g) - 1.0) < 1e-2
        # the returned gradient is the derivative of the interpolant (finite differences inside one cell)
        fd = np.array([(sdf.distances(p + 1e-9 * e)[0] - sdf.distances(p - 1e-9 * e)[0]) / 2e-9 for e in np.eye(3)])
        np.testing.assert_allclose(g, fd, atol=1e-4)


def test_gradient_of_interpolant_matches_finite_differences_on_sphere():
    fn, dims = SHAPES["sphere"]
    an, sdf = build_single(fn, dims, (H, H, H))
    rng = np.random.default_rng(4)
    P = an.voxel_to_world(rng.uniform(5, 35, size=(100, 3)))
    step = 1e-9
    for p in P:
        _, g = sdf.distance_and_gradient(p, 0, normalize=False)
        fd = np.array(
            [(sdf.distances(p + step * e)[0] - sdf.distances(p - step * e)[0]) / (2 * step) for e in np.eye(3)]
        )
        np.testing.assert_allclose(g, fd, atol=2e-4)


def test_interpolation_continuous_across_voxel_boundaries():
    fn, dims = SHAPES["sphere"]
    an, sdf = build_single(fn, dims, (H, H, H))
    rng = np.random.default_rng(5)
    for _ in range(200):
        ijk = rng.integers(3, 38, size=3).astype(float)
        axis = rng.integers(0, 3)
        other = rng.uniform(0, 1, size=3)
        other[axis] = 0.0
        face = ijk + other
        eps = np.zeros(3)
        eps[axis] = 1e-9
        a = sdf.distances(an.voxel_to_world(face - eps))[0]
        b = sdf.distances(an.voxel_to_world(face + eps))[0]
        assert abs(a - b) < 1e-11
    # at a voxel centre the interpolant equals the stored value
    f = sdf.field(0)
    (lo, _hi) = sdf.box(0)
    ijk = np.array([20, 21, 19])
    assert sdf.distances(an.voxel_to_world(ijk))[0] == pytest.approx(float(f[tuple(ijk - np.array(lo))]), abs=1e-12)


def test_anisotropic_spacing_honoured():
    sp = (0.15e-3, 0.2e-3, 0.4e-3)
    for fn in (
        slab((0.0, 0.0, 1.0), 4.05e-3),
        slab((1.0, 0.0, 0.0), 2.03e-3),
        sphere((3.0e-3, 4.0e-3, 6.1e-3), 2.2e-3),
    ):
        an, sdf = build_single(fn, (40, 40, 30), sp)
        rng = np.random.default_rng(6)
        lo, hi = an.bounds()
        P = rng.uniform(lo, hi, size=(4000, 3))
        d = fn(P)
        keep = np.abs(d) < sdf.band - 2 * max(sp)
        err = np.abs(sdf.distances_batch(P[keep])[:, 0] - d[keep])
        assert err.max() <= 0.5 * max(sp) + 1e-9
    # along each axis the field grows at 1 m/m: a field computed with the wrong spacing would not
    for axis, offset in ((0, 2.03e-3), (1, 3.01e-3), (2, 4.05e-3)):
        n = np.eye(3)[axis]
        an, sdf = build_single(slab(n, offset), (40, 40, 30), sp)
        t = np.linspace(offset + 0.5e-3, offset + 2.5e-3, 40)
        P = np.full((40, 3), 1.5e-3)
        P[:, axis] = t
        slope = np.polyfit(t, sdf.distances_batch(P)[:, 0], 1)[0]
        assert slope == pytest.approx(1.0, abs=1e-2)


def test_slab_error_follows_the_normal_spacing_on_anisotropic_grid():
    sp = (0.1e-3, 0.1e-3, 0.4e-3)
    fn = slab((0.0, 0.0, 1.0), 3.0e-3)
    an, sdf = build_single(fn, (20, 20, 30), sp)
    z = np.linspace(3.3e-3, 5.5e-3, 50)
    P = np.column_stack([np.full(50, 1e-3), np.full(50, 1e-3), z])
    err = sdf.distances_batch(P)[:, 0] - fn(P)
    assert np.abs(err).max() <= 0.5 * sp[2] + 1e-9


def test_rotated_affine_matches_axis_aligned():
    fn = sphere((4.0e-3, 4.0e-3, 4.0e-3), 2.0e-3)
    an_a, sdf_a = build_single(fn, (40, 40, 40), (H, H, H))
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    affine = np.eye(4)
    affine[:3, :3] = R * H
    affine[:3, 3] = [0.01, -0.02, 0.003]
    an_r = Anatomy(an_a.labels, affine, an_a.structures, an_a.label_values)
    sdf_r = SignedDistanceField.build(an_r)
    rng = np.random.default_rng(7)
    U = rng.uniform(3, 36, size=(300, 3))
    np.testing.assert_allclose(
        sdf_r.distances_batch(an_r.voxel_to_world(U)), sdf_a.distances_batch(an_a.voxel_to_world(U)), atol=1e-6
    )
    # the normal rotates with the grid
    p = U[0]
    _, na = sdf_a.distance_and_gradient(an_a.voxel_to_world(p), 0)
    _, nr = sdf_r.distance_and_gradient(an_r.voxel_to_world(p), 0)
    np.testing.assert_allclose(nr, R @ na, atol=1e-6)


def test_batch_and_single_agree_and_fused_query():
    X = voxel_centres((40, 36, 30), (H, H, H))
    labels = np.zeros((40, 36, 30), dtype=np.int16)
    labels[sphere((2e-3, 2e-3, 2e-3), 1e-3)(X) <= 0] = 1
    labels[X[..., 2] > 4e-3] = 2
    an = Anatomy.from_spacing(labels, (H, H, H), two_structure_table(), {"a": 1, "b": 2})
    sdf = SignedDistanceField.build(an)
    rng = np.random.default_rng(8)
    lo, hi = an.bounds()
    P = rng.uniform(lo - 2e-3, hi + 2e-3, size=(400, 3))
    batch = sdf.distances_batch(P)
    single = np.array([sdf.distances(p) for p in P])
    np.testing.assert_allclose(batch, single, atol=1e-12)
    for p in P[:50]:
        d, n, g = sdf.distances_and_closest_normal(p)
        assert n == int(np.argmin(d))
        np.testing.assert_allclose(d, sdf.distances(p), atol=0)
        _, g2 = sdf.distance_and_gradient(p, n)
        np.testing.assert_allclose(g, g2, atol=1e-12)


def test_outside_box_returns_clamped_band_and_fields_are_cropped():
    fn = sphere((3e-3, 3e-3, 3e-3), 0.8e-3)
    X = voxel_centres((120, 120, 120), (H, H, H))
    labels = (fn(X) <= 0).astype(np.int16)
    an = Anatomy.from_spacing(labels, (H, H, H), one_structure_table(), {"shape": 1})
    sdf = SignedDistanceField.build(an)
    lo, hi = sdf.box(0)
    assert all(h - low < 60 for low, h in zip(lo, hi, strict=True))  # cropped, not the 120^3 volume
    assert sdf.nbytes < 120**3 * 4 / 10
    far = [np.array([20e-3, 20e-3, 20e-3]), np.array([-1.0, 0.0, 0.0]), np.array([1e6, -1e6, 3.0])]
    for p in far:
        assert sdf.distances(p)[0] == sdf.band
        d, g = sdf.distance_and_gradient(p, 0)
        assert d == sdf.band and np.all(g == 0)
    assert np.all(sdf.distances_batch(np.array(far))[:, 0] == sdf.band)
    f = sdf.field(0)
    assert f.max() <= sdf.band and f.min() >= -sdf.band
    with pytest.raises(ValueError):
        f[0, 0, 0] = 1.0


def test_clamped_beyond_band_and_exact_against_scipy_inside_band():
    fn = sphere((4e-3, 4e-3, 4e-3), 2.5e-3)
    an, sdf = build_single(fn, (40, 40, 40), (H, H, H))
    occ = an.mask("shape")
    lo, hi = sdf.box(0)
    sl = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    ref = ndi.distance_transform_edt(~occ, sampling=H) - ndi.distance_transform_edt(occ, sampling=H)
    ref = np.where(ref > 0, ref - H / 2, ref + H / 2)
    np.testing.assert_allclose(sdf.field(0), np.clip(ref, -sdf.band, sdf.band)[sl], atol=1e-7)


def test_default_band_is_largest_margin_plus_burr_plus_margin():
    fn = sphere((2e-3, 2e-3, 2e-3), 1e-3)
    X = voxel_centres((20, 20, 20), (H, H, H))
    table = StructureTable((Structure("shape", "critical", 2.0e-3, 0.8),))
    an = Anatomy.from_spacing((fn(X) <= 0).astype(np.int16), (H, H, H), table, {"shape": 1})
    assert SignedDistanceField.build(an, burr_radius=1e-3).band == pytest.approx(3.5e-3)
    assert SignedDistanceField.build(an, band=1e-3).band == pytest.approx(1e-3)


def test_bad_input_raises_named_errors():
    fn, dims = SHAPES["sphere"]
    an, sdf = build_single(fn, dims, (H, H, H))
    with pytest.raises(InputError, match="p"):
        sdf.distances([0.0, np.nan, 0.0])
    with pytest.raises(InputError):
        sdf.distances([0.0, 0.0])
    with pytest.raises(InputError, match="P"):
        sdf.distances_batch(np.zeros((3, 2)))
    with pytest.raises(InputError, match="index"):
        sdf.distance_and_gradient([0.0, 0.0, 0.0], 3)
    with pytest.raises(InputError, match="index"):
        sdf.field(-1)
    with pytest.raises(InputError, match="index"):
        sdf.box(1)
    with pytest.raises(ConfigError, match="band"):
        SignedDistanceField.build(an, band=-1.0)
    flat = Anatomy.from_spacing(np.ones((5, 5, 1), dtype=np.int16), (H, H, H), one_structure_table(), {"shape": 1})
    with pytest.raises(AnatomyError, match="labels"):
        SignedDistanceField.build(flat)
    skew = np.eye(4)
    skew[:3, :3] = [[H, 0.5 * H, 0], [0, H, 0], [0, 0, H]]
    with pytest.raises(AnatomyError, match="affine"):
        SignedDistanceField.build(Anatomy(an.labels, skew, an.structures, an.label_values))


def test_signed_distance_of_empty_and_full_occupancy():
    assert np.all(signed_distance(np.zeros((4, 4, 4), bool), (H, H, H), 1e-3) == np.float32(1e-3))
    assert np.all(signed_distance(np.ones((4, 4, 4), bool), (H, H, H), 1e-3) == np.float32(-1e-3))
